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
      - alert: GuardADServerErrors
        expr: >-
          sum by (job) (rate(guardad_errors_total{error=~"INTERNAL|NOT_READY|DEADLINE_EXCEEDED"}[5m]))
          / sum by (job) (rate(guardad_request_seconds_count[5m])) > 0.01
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "GuardAD ({{ $labels.job }}): more than 1% of requests fail on the server side"
          description: >-
            guardad_errors_total counts REST and gRPC errors by the error table's reason; INTERNAL (a bug),
            NOT_READY (a part not ready) and DEADLINE_EXCEEDED are the server's, not the caller's. See the
            dashboard's "Errors by transport and error" panel and the logs.
      - alert: GuardADRuleVersionsDiffer
        expr: count by (job) (count by (job, rules_version) (guardad_build_info{rules_version!=""} > 0)) > 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "GuardAD ({{ $labels.job }}): replicas decide with different rule sets"
          description: >-
            guardad_build_info shows more than one rules_version for 10 minutes: a reload reached only some
            processes (SIGHUP every one, or roll the pods). Decisions carry their rules_version.
