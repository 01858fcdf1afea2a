"""Checks of the ops kit in deploy/: every file parses, the compose file mounts what
exists, the dashboard and the rules refer only to metrics (and labels) that a live
scrape of the real server has, and promtool accepts the config, the rules, the rules'
unit tests and the scrape.

The server is the built binary (ADASPACE_BIN, or target/release/adaspace), started on
loopback with a temporary data directory and driven through the Python client until
every family has samples: named and unnamed sessions, a recorded batch, a manual Adapt
that swaps, calls that fail, an open stream.

promtool comes from Debian's `prometheus` package (scripts/test-all unpacks it into
the target directory with `apt-get download`; PROMTOOL names it). Without it the
promtool tests are skipped, unless ADASPACE_REQUIRE_PROMTOOL=1 (CI sets it), when they
fail.
"""

import json
import os
import re
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import yaml

import adaspace

DEPLOY = Path(__file__).resolve().parent.parent
RULES = sorted((DEPLOY / "prometheus" / "rules").glob("*.yml"))
RULE_TESTS = sorted((DEPLOY / "prometheus" / "tests").glob("*.yml"))
DASHBOARDS = sorted((DEPLOY / "grafana" / "dashboards").glob("*.json"))

# A metric name in PromQL: our families and the process ones, or a recorded series.
METRIC = re.compile(r"(?<![\w:\"])((?:adaspace|process)_[a-z0-9_]+|adaspace:[a-z0-9_:]+|up)(?![\w:(])")
# A selector with label matchers: name{...}.
SELECTOR = re.compile(r"((?:adaspace|process)_[a-z0-9_]+|up)\{([^}]*)\}")
MATCHER = re.compile(r"\s*([a-zA-Z_]\w*)\s*(=~|!~|!=|=)\s*\"((?:[^\"\\]|\\.)*)\"\s*,?")
# Labels Prometheus adds to every scraped series.
TARGET_LABELS = {"job", "instance"}


def promtool():
    found = os.environ.get("PROMTOOL") or shutil.which("promtool")
    if found:
        return found
    if os.environ.get("ADASPACE_REQUIRE_PROMTOOL") == "1":
        pytest.fail("ADASPACE_REQUIRE_PROMTOOL=1 but no promtool (PROMTOOL or PATH)")
    pytest.skip("no promtool (PROMTOOL or PATH)")


def parse_exposition(text):
    """{family: type} and {sample name: [label dicts]} of a scrape."""
    types, series = {}, {}
    for line in text.splitlines():
        if line.startswith("# TYPE "):
            _, _, name, kind = line.split(" ", 3)
            types[name] = kind
        elif line and not line.startswith("#"):
            head = line.rsplit(" ", 1)[0]
            name, _, labels = head.partition("{")
            pairs = dict(
                (m.group(1), m.group(3)) for m in MATCHER.finditer(labels.rstrip("}"))
            )
            series.setdefault(name, []).append(pairs)
    return types, series


@pytest.fixture(scope="module")
def scrape():
    """The /metrics text of a real server that has served every kind of call."""
    with adaspace.LocalServer(metrics_listen="127.0.0.1:0") as server:
        deadline = time.monotonic() + 60
        addr = None
        while addr is None:
            m = re.search(r"metrics listening on http://([^/\s]+)/metrics", server.log_tail(200))
            if m:
                addr = m.group(1)
            elif time.monotonic() > deadline:
                pytest.fail("hang guard: no metrics address in the log\n" + server.log_tail())
            else:
                time.sleep(0.05)
        with adaspace.Client(server.target) as client:
            named = client.create_session(low=[-1.0, -1.0], high=[1.0, 1.0], size=85,
                                          adaptation="manual", name="ops-kit")
            client.create_session(low=[0.0], high=[1.0], size=7, adaptation="off")
            rows = np.random.default_rng(0).normal(0.5, 0.1, size=(512, 2))
            named.nearest(rows, k=4)
            assert named.adapt().swapped
            named.stats()
            with pytest.raises(adaspace.NotFound):
                client.session("00000000-0000-4000-8000-000000000000").stats()
            client.list_sessions()
            text = urllib.request.urlopen(f"http://{addr}/metrics", timeout=30).read().decode()
    return text


def rule_exprs():
    for path in RULES:
        for group in yaml.safe_load(path.read_text())["groups"]:
            for rule in group["rules"]:
                yield path.name, rule.get("record") or rule.get("alert"), rule["expr"]


def dashboard_exprs():
    for path in DASHBOARDS:
        for panel in json.loads(path.read_text())["panels"]:
            for target in panel.get("targets", []):
                yield path.name, panel["title"], target["expr"]


def recorded_names():
    return {
        rule["record"]
        for path in RULES
        for group in yaml.safe_load(path.read_text())["groups"]
        for rule in group["rules"]
        if "record" in rule
    }


def test_every_file_of_the_kit_parses_and_the_compose_file_mounts_what_exists():
    compose = yaml.safe_load((DEPLOY / "compose.yaml").read_text())
    assert set(compose["services"]) == {"adaspace", "prometheus", "grafana"}
    for name, service in compose["services"].items():
        for volume in service.get("volumes", []):
            source = volume.split(":")[0]
            if source.startswith("."):
                assert (DEPLOY / source).exists(), f"{name} mounts missing {source}"
    assert (DEPLOY / compose["services"]["adaspace"]["build"]["context"] / "Dockerfile").is_file()
    prom = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    assert prom["scrape_configs"][0]["static_configs"][0]["targets"] == ["adaspace:9464"]
    for provisioning in (DEPLOY / "grafana" / "provisioning").rglob("*.yml"):
        assert yaml.safe_load(provisioning.read_text())["apiVersion"] == 1
    ds = yaml.safe_load((DEPLOY / "grafana/provisioning/datasources/prometheus.yml").read_text())
    uid = ds["datasources"][0]["uid"]
    assert DASHBOARDS and RULES
    for path in DASHBOARDS:
        board = json.loads(path.read_text())
        ids = [p["id"] for p in board["panels"]]
        assert len(ids) == len(set(ids)), f"{path.name}: duplicate panel ids"
        for panel in board["panels"]:
            if panel["type"] != "row":
                assert panel["datasource"]["uid"] == uid, panel["title"]
                assert panel["targets"], panel["title"]


def test_the_dashboard_covers_what_an_operator_asks_first():
    exprs = " ".join(e for _, _, e in dashboard_exprs())
    for needed in [
        "adaspace_queries_total", "adaspace_request_seconds_bucket",
        "adaspace_grpc_request_seconds_bucket", "adaspace_grpc_requests_total",
        "adaspace_sessions", "adaspace_swaps_total", "adaspace_refused_swaps_total",
        "adaspace_session_sample_mean_error", "adaspace_session_buffer_fill",
        "process_resident_memory_bytes", "process_cpu_seconds_total",
    ]:
        assert needed in exprs, needed


def test_every_metric_and_label_the_rules_and_dashboard_query_is_in_a_live_scrape(scrape):
    types, series = parse_exposition(scrape)
    recorded = recorded_names()
    missing = []
    exprs = list(rule_exprs()) + list(dashboard_exprs())
    assert len(exprs) > 20
    for where, what, expr in exprs:
        names = set(METRIC.findall(expr))
        assert names, f"{where} {what}: no metric found in {expr!r}"
        for name in names:
            if name == "up":
                continue  # Prometheus's own, per target.
            if ":" in name:
                if name not in recorded:
                    missing.append(f"{where} {what}: recorded series {name} is not recorded")
                continue
            base = re.sub(r"_(bucket|sum|count)$", "", name)
            if name != base and types.get(base) != "histogram":
                missing.append(f"{where} {what}: {name}, but {base} is not a histogram")
            elif name not in series:
                missing.append(f"{where} {what}: {name} has no series in the scrape")
        for name, matchers in SELECTOR.findall(expr):
            known = set().union(*(s.keys() for s in series.get(name, [{}]))) | TARGET_LABELS
            for m in MATCHER.finditer(matchers):
                if m.group(1) not in known:
                    missing.append(f"{where} {what}: {name} has no label {m.group(1)}")
    assert not missing, "\n".join(missing)


def test_the_check_itself_catches_a_misspelt_metric(scrape):
    _, series = parse_exposition(scrape)
    assert "adaspace_refused_swaps_total" in series
    assert "adaspace_refused_swap_total" not in series
    assert set(METRIC.findall('sum(rate(adaspace_x_total{code!="OK"}[5m])) / adaspace:y')) == {
        "adaspace_x_total", "adaspace:y"}


def run(*args, stdin=None):
    r = subprocess.run(args, input=stdin, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"{' '.join(args)}:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_promtool_accepts_the_config_the_rules_and_the_rules_unit_tests():
    tool = promtool()
    run(tool, "check", "config", str(DEPLOY / "prometheus" / "prometheus.yml"))
    run(tool, "check", "rules", *map(str, RULES))
    assert RULE_TESTS
    run(tool, "test", "rules", *map(str, RULE_TESTS))


def test_promtool_accepts_the_scrape(scrape):
    tool = promtool()
    run(tool, "check", "metrics", stdin=scrape)
