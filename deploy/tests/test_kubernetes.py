"""Checks of the Kubernetes manifests in deploy/kubernetes/: every resource validates
against Kubernetes' OpenAPI schemas (kubernetes-validate, strict: an unknown or
misspelt field fails), and the invariants the deployment relies on hold: the
StatefulSet's headless Service, selectors that select the pods, a volume per replica
on --data-dir, native gRPC probes on the plaintext health-only port, the hardened
securityContext, memory sized for the flags the container runs, scrape annotations on
the metrics port, TLS and token from Secrets, a PodDisruptionBudget, and every flag the
container runs existing in the built `adaspace serve --help`.

`kubectl --dry-run=client` is no help offline: it needs a server's API discovery
before it reads a manifest, so the schema check is kubernetes-validate (pip).
"""

from __future__ import annotations

import copy
import re
import subprocess
from pathlib import Path

import kubernetes_validate
import pytest
import yaml

import adaspace

K8S = Path(__file__).resolve().parent.parent / "kubernetes"
BASE = sorted(K8S.glob("*.yaml"))
OPTIONAL = sorted((K8S / "optional").glob("*.yaml"))
# The oldest release the manifests promise (grpc probes are GA since 1.27,
# persistentVolumeClaimRetentionPolicy is on by default since 1.27) and the newest
# schema the package ships.
VERSIONS = ["1.30.0", kubernetes_validate.latest_version()]
# What the sizing assumes of a budgeted point and of a buffered sample (docs/operations.md, "Memory").
BYTES_PER_POINT = 512
BYTES_PER_SAMPLE_DIM = 8
# Idle server plus the metrics recorder, rounded up (docs/benchmarks.md, "Soak").
BASE_MIB = 30


def load(path):
    return [d for d in yaml.safe_load_all(path.read_text()) if d]


def resources():
    return {(d["kind"], d["metadata"]["name"]): d for p in BASE for d in load(p)}


def statefulset():
    return resources()[("StatefulSet", "adaspace")]


def container():
    (c,) = statefulset()["spec"]["template"]["spec"]["containers"]
    return c


def flags(c):
    """`--name=value` args as {name: value} (the manifests always use the = form)."""
    out = {}
    for a in c["args"][1:]:
        m = re.fullmatch(r"--([a-z0-9-]+)=(.*)", a)
        assert m, f"arg {a!r}: write flags as --name=value"
        out[m.group(1)] = m.group(2)
    return out


def parse_memory(q):
    units = {"Ki": 2**10, "Mi": 2**20, "Gi": 2**30}
    m = re.fullmatch(r"(\d+)(Ki|Mi|Gi)", q)
    assert m, q
    return int(m.group(1)) * units[m.group(2)]


def test_there_are_manifests():
    kinds = {kind for kind, _ in resources()}
    assert {"StatefulSet", "Service", "PodDisruptionBudget"} <= kinds


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("path", BASE, ids=lambda p: p.name)
def test_every_resource_validates_against_the_schema(path, version):
    for doc in load(path):
        kubernetes_validate.validate(doc, version, strict=True)


def test_the_schema_check_bites():
    """A misspelt field and a wrong type are refused, so passing means something."""
    sts = copy.deepcopy(statefulset())
    sts["spec"]["template"]["spec"]["containers"][0]["readinesProbe"] = {"grpc": {"port": 8081}}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(sts, VERSIONS[-1], strict=True)
    sts = copy.deepcopy(statefulset())
    sts["spec"]["replicas"] = "three"
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(sts, VERSIONS[-1], strict=True)


def test_the_servicemonitor_scrapes_the_metrics_port():
    # Its CRD has no schema in the package: checked by hand.
    (sm,) = [d for p in OPTIONAL for d in load(p) if d["kind"] == "ServiceMonitor"]
    assert sm["apiVersion"] == "monitoring.coreos.com/v1"
    svc = resources()[("Service", "adaspace")]
    assert sm["spec"]["selector"]["matchLabels"].items() <= svc["metadata"]["labels"].items()
    assert [e["port"] for e in sm["spec"]["endpoints"]] == ["metrics"]
    assert "metrics" in [p["name"] for p in svc["spec"]["ports"]]


def test_the_statefulset_has_a_headless_service_and_a_volume_per_replica():
    sts, svc = statefulset(), resources()[("Service", sts_name := "adaspace")]
    assert sts["spec"]["serviceName"] == sts_name
    assert svc["spec"]["clusterIP"] == "None"
    pod_labels = sts["spec"]["template"]["metadata"]["labels"]
    assert sts["spec"]["selector"]["matchLabels"].items() <= pod_labels.items()
    assert svc["spec"]["selector"].items() <= pod_labels.items()
    pdb = resources()[("PodDisruptionBudget", "adaspace")]
    assert pdb["spec"]["selector"]["matchLabels"].items() <= pod_labels.items()
    assert pdb["spec"]["maxUnavailable"] == 1
    (claim,) = sts["spec"]["volumeClaimTemplates"]
    mounts = {m["name"]: m["mountPath"] for m in container()["volumeMounts"]}
    assert mounts[claim["metadata"]["name"]] == flags(container())["data-dir"]
    # Service ports point at container ports that exist.
    names = {p["name"]: p["containerPort"] for p in container()["ports"]}
    for port in svc["spec"]["ports"]:
        assert port["targetPort"] in names, port


def test_probes_are_native_grpc_on_the_health_only_listener():
    c, f = container(), flags(container())
    health_port = int(f["health-listen"].rsplit(":", 1)[1])
    assert health_port in [p["containerPort"] for p in c["ports"]]
    # The API port serves TLS, which kubelet's grpc probe cannot speak.
    assert "tls-cert" in f and f["listen"].rsplit(":", 1)[1] != str(health_port)
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        assert c[probe]["grpc"]["port"] == health_port, probe
    assert c["readinessProbe"]["grpc"]["service"] == "adaspace.v1.ActionSpace"
    # The pod must outlive the server's own drain (grace) plus the persist.
    grace = float(f["shutdown-grace-secs"])
    assert statefulset()["spec"]["template"]["spec"]["terminationGracePeriodSeconds"] >= grace + 10


def test_security_context_is_hardened():
    pod = statefulset()["spec"]["template"]["spec"]
    psc, csc = pod["securityContext"], container()["securityContext"]
    dockerfile = (K8S.parent.parent / "Dockerfile").read_text()
    uid = int(re.search(r"^USER (\d+):(\d+)$", dockerfile, re.M).group(1))
    assert psc["runAsNonRoot"] is True and psc["runAsUser"] == uid and psc["fsGroup"] == uid
    assert psc["seccompProfile"]["type"] == "RuntimeDefault"
    assert csc["readOnlyRootFilesystem"] is True
    assert csc["allowPrivilegeEscalation"] is False
    assert csc["capabilities"]["drop"] == ["ALL"] and "add" not in csc["capabilities"]
    assert pod["automountServiceAccountToken"] is False


def serve_help():
    binary = adaspace.find_binary()
    assert binary, "no adaspace binary (ADASPACE_BIN, or cargo build --release)"
    return subprocess.run(
        [binary, "serve", "--help"], capture_output=True, text=True, check=True, timeout=30
    ).stdout


def serve_default(help_text, flag):
    """The `[default: N]` clap prints for `--flag` (a flag the manifest leaves out gets it)."""
    m = re.search(rf"--{flag} <[A-Z_]+>\n(?:.*\n)*?.*\[default: (\d+)\]", help_text)
    assert m, f"--{flag} has no default in `adaspace serve --help`"
    return int(m.group(1))


def test_memory_is_sized_for_the_flags():
    c, f = container(), flags(container())
    help_text = serve_help()
    req, lim = c["resources"]["requests"], c["resources"]["limits"]
    assert parse_memory(req["memory"]) == parse_memory(lim["memory"]), "requests = limits"
    assert "cpu" in req and "cpu" in lim
    # The default budget reads the node's memory, not the container's limit.
    points = int(f["max-total-points"])
    sessions = int(f["max-sessions"])
    dims = int(f.get("max-dims", serve_default(help_text, "max-dims")))
    samples = int(f.get("buffer-samples", serve_default(help_text, "buffer-samples")))
    need = points * BYTES_PER_POINT + sessions * samples * dims * BYTES_PER_SAMPLE_DIM + BASE_MIB * 2**20
    assert need <= parse_memory(lim["memory"]), f"{need / 2**20:.0f} MiB needed"


def test_scrape_annotations_name_the_metrics_port():
    ann = statefulset()["spec"]["template"]["metadata"]["annotations"]
    port = flags(container())["metrics-listen"].rsplit(":", 1)[1]
    assert ann["prometheus.io/scrape"] == "true"
    assert ann["prometheus.io/port"] == port
    assert int(port) in [p["containerPort"] for p in container()["ports"]]


def test_tls_and_token_come_from_secrets():
    pod, c, f = statefulset()["spec"]["template"]["spec"], container(), flags(container())
    secrets = {v["name"]: v["secret"]["secretName"] for v in pod["volumes"] if "secret" in v}
    mounts = {m["mountPath"]: m["name"] for m in c["volumeMounts"]}
    for flag, secret, key in (
        ("tls-cert", "adaspace-tls", "tls.crt"),
        ("tls-key", "adaspace-tls", "tls.key"),
        ("auth-token-file", "adaspace-token", "token"),
    ):
        path = Path(f[flag])
        assert path.name == key, flag
        assert secrets[mounts[str(path.parent)]] == secret, flag
    for m in c["volumeMounts"]:
        if m["name"] in secrets:
            assert m["readOnly"] is True


def test_every_flag_the_container_runs_exists():
    c = container()
    assert c["args"][0] == "serve"
    help_text = serve_help()
    known = set(re.findall(r"--([a-z0-9-]+)", help_text))
    missing = sorted(set(flags(c)) - known)
    assert not missing, f"not flags of `adaspace serve`: {missing}"
    envs = set(re.findall(r"env: (ADASPACE_[A-Z_]+)", help_text))
    for e in c.get("env", []):
        if e["name"].startswith("ADASPACE_"):
            assert e["name"] in envs, e["name"]
