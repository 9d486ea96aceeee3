"""Prometheus and Grafana config: the scrape reaches the gateway's /metrics, and every metric (and label) the
dashboard queries is one the gateway's registry really exports."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from typing import Any

import pytest
from prometheus_client import CollectorRegistry
from prometheus_client.metrics import MetricWrapperBase

from services.gateway.metrics import GatewayMetrics
from services.logic.metrics import LogicMetrics
from tests.deploy.helpers import ROOT, compose_env, health_routes, load_compose, load_yaml

PROMETHEUS = ROOT / "deploy" / "prometheus" / "prometheus.yml"
ALERTS = ROOT / "deploy" / "prometheus" / "alerts.yml"
GRAFANA = ROOT / "deploy" / "grafana"
DASHBOARD = GRAFANA / "dashboards" / "guardad.json"

SUFFIXES = {"counter": ("_total", "_created"), "histogram": ("_bucket", "_count", "_sum", "_created")}


def exported() -> dict[str, set[str]]:
    """Series name → label names, from a live GatewayMetrics + LogicMetrics registry (what /metrics serves)."""
    registry = CollectorRegistry()
    holders = [GatewayMetrics(registry), LogicMetrics(registry)]
    labels: dict[str, set[str]] = {}
    for holder in holders:
        for metric in vars(holder).values():
            if isinstance(metric, MetricWrapperBase):
                labels[metric._name] = set(metric._labelnames)
    series: dict[str, set[str]] = {}
    for family in registry.collect():
        base = set(labels[family.name])
        for suffix in SUFFIXES.get(family.type, ("",)):
            series[family.name + suffix] = base | ({"le"} if suffix == "_bucket" else set())
    return series


def dashboard_exprs(panels: list[dict[str, Any]]) -> Iterator[tuple[str, str]]:
    for panel in panels:
        yield from dashboard_exprs(panel.get("panels", []))
        for target in panel.get("targets", []):
            yield panel["title"], target["expr"]


@pytest.fixture(scope="module")
def dashboard() -> dict[str, Any]:
    return json.loads(DASHBOARD.read_text(encoding="utf-8"))


def test_prometheus_scrapes_the_gateway_metrics() -> None:
    config = load_yaml(PROMETHEUS)
    (job,) = [j for j in config["scrape_configs"] if j["job_name"] == "guardad-gateway"]
    path = job.get("metrics_path", "/metrics")
    assert path in health_routes()["gateway"]
    gateway_port = int(compose_env(load_compose()["services"]["gateway"])["GUARDAD_PORT"])
    targets: set[tuple[str, int]] = set()
    for sd in job.get("dns_sd_configs", []):
        targets |= {(name, int(sd["port"])) for name in sd["names"]}
    for static in job.get("static_configs", []):
        for target in static["targets"]:
            host, _, port = target.rpartition(":")
            targets.add((host, int(port)))
    assert targets == {("gateway", gateway_port)}


def test_alert_rules_are_loaded_and_query_exported_metrics() -> None:
    config = load_yaml(PROMETHEUS)
    mounts = dict(str(v).split(":")[:2] for v in load_compose()["services"]["prometheus"]["volumes"])
    assert config["rule_files"] == [mounts["./deploy/prometheus/alerts.yml"]]
    series = exported()
    rules = {r["alert"]: r for group in load_yaml(ALERTS)["groups"] for r in group["rules"]}
    for name, rule in rules.items():
        used = set(re.findall(r"\bguardad_[a-z_]+\b", rule["expr"]))
        assert used and used <= set(series), f"{name}: {sorted(used - set(series))} are not exported"
        allowed = set().union(*(series[metric] for metric in used)) | {"job", "instance"}
        matched = set(re.findall(r"([a-z_]+)\s*(?:=~|!~|!=|=)\s*\"", rule["expr"]))
        grouped = {
            label.strip()
            for clause in re.findall(r"\b(?:by|without)\s*\(([^)]*)\)", rule["expr"])
            for label in clause.split(",")
        }
        assert matched | grouped <= allowed, f"{name}: {sorted((matched | grouped) - allowed)} are not labels"
        assert rule["labels"]["severity"] and rule["annotations"]["summary"], name
    # A dependency down is alerted on by name (it no longer takes a replica out of readiness).
    down = rules["GuardADDependencyDown"]
    assert down["expr"] == "guardad_dependency_up == 0" and series["guardad_dependency_up"] == {"dependency"}
    assert "{{ $labels.dependency }}" in down["annotations"]["summary"]


def test_grafana_provisioning() -> None:
    services = load_compose()["services"]
    (datasource,) = load_yaml(GRAFANA / "provisioning" / "datasources" / "prometheus.yml")["datasources"]
    assert datasource["type"] == "prometheus"
    match = re.fullmatch(r"http://([^:/]+):(\d+)", datasource["url"])
    assert match and match.group(1) in services
    assert any(str(p).endswith(f":{match.group(2)}") for p in services["prometheus"]["ports"])
    (provider,) = load_yaml(GRAFANA / "provisioning" / "dashboards" / "guardad.yml")["providers"]
    mounts = dict(str(v).split(":")[:2] for v in services["grafana"]["volumes"])
    assert mounts["./deploy/grafana/dashboards"] == provider["options"]["path"]
    assert mounts["./deploy/grafana/provisioning"] == "/etc/grafana/provisioning"


def test_dashboard_is_valid_json_with_unique_panel_ids(dashboard: dict[str, Any]) -> None:
    assert dashboard["uid"] == "guardad" and dashboard["panels"]
    ids = [p["id"] for p in dashboard["panels"]]
    assert len(ids) == len(set(ids))
    for panel in dashboard["panels"]:
        assert {"x", "y", "w", "h"} <= set(panel["gridPos"])
        if panel["type"] != "row":
            assert panel["targets"], panel["title"]


def test_dashboard_queries_only_exported_metrics_and_labels(dashboard: dict[str, Any]) -> None:
    series = exported()
    for title, expr in dashboard_exprs(dashboard["panels"]):
        used = set(re.findall(r"\bguardad_[a-z_]+\b", expr))
        assert used, f"{title}: {expr}"
        unknown = used - set(series)
        assert not unknown, f"{title}: {sorted(unknown)} are not exported"
        allowed = set().union(*(series[name] for name in used)) | {"job", "instance"}
        grouped = {
            label.strip()
            for clause in re.findall(r"\b(?:by|without)\s*\(([^)]*)\)", expr)
            for label in clause.split(",")
        }
        matchers = set(re.findall(r"([a-z_]+)\s*=~?", expr))
        legend = set(re.findall(r"\{\{(\w+)\}\}", json.dumps(dashboard)))
        assert grouped <= allowed, f"{title}: grouping by {sorted(grouped - allowed)}"
        assert matchers <= allowed, f"{title}: matching on {sorted(matchers - allowed)}"
        assert legend <= set().union(*series.values()) | {"job", "instance"}


def test_dashboard_covers_the_gateway_metrics(dashboard: dict[str, Any]) -> None:
    text = " ".join(expr for _, expr in dashboard_exprs(dashboard["panels"]))
    for name in (
        "guardad_request_seconds_bucket",
        "guardad_stage_seconds_bucket",
        "guardad_decisions_total",
        "guardad_violations_total",
        "guardad_revisions_total",
        "guardad_fallbacks_total",
        "guardad_degraded_total",
        "guardad_errors_total",
        "guardad_build_info",
    ):
        assert name in text, name
    # Errors are counted by transport and by the error table's reason, the same over REST and gRPC.
    assert exported()["guardad_errors_total"] == {"transport", "error"}
    assert exported()["guardad_build_info"] == {"version", "rules_version"}
    assert "sum by (transport, error) (rate(guardad_errors_total" in text
    assert "histogram_quantile(0.5, sum by (le, transport, method)" in text
    assert "histogram_quantile(0.99, sum by (le, transport, method)" in text
