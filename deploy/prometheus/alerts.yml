# Alert rules for GuardAD (loaded by deploy/prometheus/prometheus.yml; with the Prometheus Operator, wrap the
# groups in a PrometheusRule). A dependency that is down does not make a replica unready: the guard keeps
# answering, degraded (no session history, conservative policy), so it is alerted on here instead.
groups:
  - name: guardad
    rules:
      - alert: GuardADDependencyDown
        expr: guardad_dependency_up == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "GuardAD: {{ $labels.dependency }} is down (seen from {{ $labels.instance }})"
          description: >-
            {{ $labels.instance }} ({{ $labels.job }}) cannot reach {{ $labels.dependency }}. Steps are still
            answered: without Redis they are decided without history and marked degraded; without a remote
            revision service revisions fall back to the guaranteed-safe action. See /health/deps.
      - alert: GuardADDegradedAnswers
        expr: sum by (job) (rate(guardad_degraded_total[5m])) > 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "GuardAD ({{ $labels.job }}) answers degraded steps"
          description: >-
            Decisions are being made without session history (guardad_degraded_total rises): the window
            store was unreachable for those steps.
