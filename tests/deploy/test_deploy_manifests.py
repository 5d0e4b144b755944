"""deploy/kubernetes: every manifest validates against the pinned Kubernetes schemas, and the
manifests agree with each other, with the image and with the service's settings and metrics."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from deploy_manifests import (
    ADAPTER_CONFIGMAP,
    ADAPTER_VALUES,
    BASE,
    KSERVE,
    KSERVE_EXTENSION_FIELDS,
    KSERVE_SCALE_METRICS,
    KUBERNETES,
    KUBERNETES_VERSION,
    OVERLAYS,
    ROOT,
    adapter_rules,
    by_kind,
    container,
    env_of,
    kserve,
    kustomizations,
    load_documents,
    rendered,
    validate,
    validate_as,
)

from artemis.service.metrics import ServiceMetrics
from artemis.service.settings import ENV_NAMES

ENV = {name: var for name, var in ENV_NAMES.items()}
KUSTOMIZATION_IDS = [str(p.relative_to(KUBERNETES)) for p in kustomizations()]


def image_uid() -> int:
    """The uid the Dockerfile gives the image's user."""
    return int(re.search(r"useradd --uid (\d+)", (ROOT / "Dockerfile").read_text()).group(1))


@pytest.fixture(scope="module")
def base() -> list[dict[str, Any]]:
    return rendered(BASE)


@pytest.fixture(scope="module")
def deployment(base: list[dict[str, Any]]) -> dict[str, Any]:
    return by_kind(base, "Deployment")


@pytest.fixture(scope="module")
def planner(deployment: dict[str, Any]) -> dict[str, Any]:
    return container(deployment)


def overlay(name: str) -> list[dict[str, Any]]:
    (path,) = [p for p in OVERLAYS if p.name == name]
    return rendered(path)


@pytest.mark.parametrize("directory", kustomizations(), ids=KUSTOMIZATION_IDS)
def test_every_rendered_resource_validates(directory: Path) -> None:
    resources = rendered(directory)
    assert resources
    for resource in resources:
        assert validate(resource) == KUBERNETES_VERSION


def test_the_adapter_configmap_validates_and_carries_the_values_rule() -> None:
    (configmap,) = load_documents(ADAPTER_CONFIGMAP)
    assert validate(configmap) == KUBERNETES_VERSION
    from_configmap, from_values = adapter_rules()
    assert from_configmap == from_values, "configmap.yaml and values.yaml must ship one rule"


def test_the_kserve_predictor_is_a_valid_pod_spec_with_kserve_scaling() -> None:
    service = kserve()
    assert (service["apiVersion"], service["kind"]) == (
        "serving.kserve.io/v1beta1",
        "InferenceService",
    )
    validate_as(service["metadata"], "objectmeta-meta-v1")
    assert set(service["spec"]) == {"predictor"}
    predictor = dict(service["spec"]["predictor"])
    extension = {k: predictor.pop(k) for k in list(predictor) if k in KSERVE_EXTENSION_FIELDS}
    validate_as(predictor, "podspec-v1")
    for key, value in extension.items():
        assert isinstance(value, KSERVE_EXTENSION_FIELDS[key]), (key, value)
    assert extension["scaleMetric"] in KSERVE_SCALE_METRICS
    assert 1 <= extension["minReplicas"] <= extension["maxReplicas"]


def test_every_manifest_file_is_checked_here() -> None:
    """No YAML under deploy/kubernetes escapes the schema checks above."""
    checked = {ADAPTER_CONFIGMAP, ADAPTER_VALUES, KSERVE}
    for directory in kustomizations():
        kustomization = yaml.safe_load((directory / "kustomization.yaml").read_text())
        checked.add(directory / "kustomization.yaml")
        entries = kustomization.get("resources", []) + [
            p["path"] for p in kustomization.get("patches", [])
        ]
        checked |= {(directory / e).resolve() for e in entries if (directory / e).is_file()}
    files = {p.resolve() for p in KUBERNETES.rglob("*.y*ml")}
    assert files - {p.resolve() for p in checked} == set()


def test_the_probes_cover_warm_up_readiness_and_liveness(planner: dict[str, Any]) -> None:
    ports = {p["name"] for p in planner["ports"]}
    startup, ready, live = (planner[k] for k in ("startupProbe", "readinessProbe", "livenessProbe"))
    assert startup["httpGet"]["path"] == "/readyz", "warm-up ends when /readyz answers 200"
    assert startup["periodSeconds"] * startup["failureThreshold"] >= 60
    assert ready["httpGet"]["path"] == "/readyz"
    assert live["httpGet"]["path"] == "/healthz"
    assert {probe["httpGet"]["port"] for probe in (startup, ready, live)} <= ports


def test_termination_grace_outlasts_the_pre_stop_pause_and_the_drain(
    deployment: dict[str, Any], planner: dict[str, Any]
) -> None:
    command = planner["lifecycle"]["preStop"]["exec"]["command"]
    assert command[0] == "sleep" and len(command) == 2
    pause_s = float(command[1])
    drain_s = float(env_of(planner)[ENV["shutdown_grace_s"]])
    grace_s = deployment["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
    assert pause_s >= 5, "endpoints need a few seconds to drop the pod"
    assert grace_s > pause_s + drain_s


def test_cpu_is_whole_cores_with_requests_equal_to_limits_and_threads_derived(
    planner: dict[str, Any],
) -> None:
    resources = planner["resources"]
    assert resources["requests"] == resources["limits"], "Guaranteed QoS"
    assert re.fullmatch(r"[1-9]\d*", str(resources["limits"]["cpu"])), "whole CPUs"
    env = env_of(planner)
    # The service sizes its threads from the CPU quota the limit sets (docs/deploy.md).
    assert ENV["threads"] not in env
    assert int(env[ENV["workers"]]) <= int(resources["limits"]["cpu"])


def test_every_artemis_variable_is_a_service_setting(planner: dict[str, Any]) -> None:
    predictor_env = env_of(kserve()["spec"]["predictor"]["containers"][0])
    for name in {*env_of(planner), *predictor_env}:
        assert not name.startswith("ARTEMIS_") or name in ENV_NAMES.values(), name


def test_the_pod_is_non_root_read_only_and_unprivileged(
    deployment: dict[str, Any], planner: dict[str, Any]
) -> None:
    pod = deployment["spec"]["template"]["spec"]
    assert pod["automountServiceAccountToken"] is False
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert pod["securityContext"]["runAsUser"] == image_uid()
    assert pod["securityContext"]["seccompProfile"] == {"type": "RuntimeDefault"}
    security = planner["securityContext"]
    assert security["allowPrivilegeEscalation"] is False
    assert security["readOnlyRootFilesystem"] is True
    assert security["capabilities"] == {"drop": ["ALL"]}
    (tmp,) = [m for m in planner["volumeMounts"] if m["mountPath"] == "/tmp"]
    (volume,) = [v for v in pod["volumes"] if v["name"] == tmp["name"]]
    assert "emptyDir" in volume


def test_the_api_key_comes_from_a_secret(planner: dict[str, Any]) -> None:
    key = env_of(planner)[ENV["api_key"]]
    assert set(key) == {"secretKeyRef"} and key["secretKeyRef"]["key"]


def test_service_pdb_and_hpa_select_the_deployment(base: list[dict[str, Any]]) -> None:
    deployment = by_kind(base, "Deployment")
    labels = deployment["spec"]["template"]["metadata"]["labels"]
    selector = deployment["spec"]["selector"]["matchLabels"]
    assert selector.items() <= labels.items()
    service = by_kind(base, "Service")
    assert service["spec"]["selector"].items() <= labels.items()
    planner = container(deployment)
    ports = {p["name"]: p["containerPort"] for p in planner["ports"]}
    assert {p["targetPort"] for p in service["spec"]["ports"]} <= set(ports)
    assert by_kind(base, "PodDisruptionBudget")["spec"]["selector"]["matchLabels"] == selector
    target = by_kind(base, "HorizontalPodAutoscaler")["spec"]["scaleTargetRef"]
    assert (target["kind"], target["name"]) == ("Deployment", deployment["metadata"]["name"])
    annotations = deployment["spec"]["template"]["metadata"]["annotations"]
    port = int(env_of(planner)[ENV["port"]])
    assert int(annotations["prometheus.io/port"]) == ports["http"] == port
    assert annotations["prometheus.io/path"] == "/metrics"


def test_the_hpa_scales_on_the_adapter_metric_of_gauges_the_service_exports(
    base: list[dict[str, Any]], planner: dict[str, Any]
) -> None:
    (metric,) = by_kind(base, "HorizontalPodAutoscaler")["spec"]["metrics"]
    assert metric["type"] == "Pods"
    (rule,) = adapter_rules()[0]
    assert metric["pods"]["metric"]["name"] == rule["name"]["as"]
    assert rule["resources"]["overrides"] == {
        "namespace": {"resource": "namespace"},
        "pod": {"resource": "pod"},
    }
    gauges = set(re.findall(r"^# TYPE (\w+) gauge$", ServiceMetrics().render().decode(), re.M))
    named = set(re.findall(r"\bartemis_\w+", rule["seriesQuery"] + rule["metricsQuery"]))
    assert named == {"artemis_in_flight", "artemis_queue_depth"}
    assert named <= gauges, f"not gauges of /metrics: {named - gauges}"
    # One request per planning run: above it, requests queue.
    target = metric["pods"]["target"]
    assert target["type"] == "AverageValue"
    assert float(target["averageValue"]) == float(env_of(planner)[ENV["workers"]])


def test_the_cpu_hpa_overlay_only_swaps_the_metric(base: list[dict[str, Any]]) -> None:
    resources = overlay("cpu-hpa")
    hpa = by_kind(resources, "HorizontalPodAutoscaler")
    (metric,) = hpa["spec"]["metrics"]
    assert metric["type"] == "Resource" and metric["resource"]["name"] == "cpu"
    assert 0 < metric["resource"]["target"]["averageUtilization"] <= 100
    base_hpa = by_kind(base, "HorizontalPodAutoscaler")
    assert {**hpa["spec"], "metrics": None} == {**base_hpa["spec"], "metrics": None}
    assert [r for r in resources if r["kind"] != "HorizontalPodAutoscaler"] == [
        r for r in base if r["kind"] != "HorizontalPodAutoscaler"
    ]


def test_the_bundle_volume_overlay_serves_a_read_only_claim(planner: dict[str, Any]) -> None:
    resources = overlay("bundle-volume")
    deployment = by_kind(resources, "Deployment")
    mounted = container(deployment)
    bundle = env_of(mounted)[ENV["bundle"]]
    (mount,) = [m for m in mounted["volumeMounts"] if bundle.startswith(m["mountPath"] + "/")]
    assert mount["readOnly"] is True
    volumes = {v["name"]: v for v in deployment["spec"]["template"]["spec"]["volumes"]}
    claim = volumes[mount["name"]]["persistentVolumeClaim"]
    assert claim["readOnly"] is True
    assert claim["claimName"] == by_kind(resources, "PersistentVolumeClaim")["metadata"]["name"]
    unchanged = {k: v for k, v in env_of(mounted).items() if k != ENV["bundle"]}
    assert unchanged == env_of(planner)


def test_kserve_runs_the_deployments_container(planner: dict[str, Any]) -> None:
    predictor = kserve()["spec"]["predictor"]
    (served,) = predictor["containers"]
    assert env_of(served) == env_of(planner)
    for key in ("resources", "securityContext"):
        assert served[key] == planner[key], key
    assert served["image"] == planner["image"]
    assert [p["containerPort"] for p in served["ports"]] == [
        p["containerPort"] for p in planner["ports"]
    ]
    env = env_of(served)
    workers, queue = int(env[ENV["workers"]]), int(env[ENV["queue_size"]])
    assert predictor["containerConcurrency"] == workers + queue, "what the service admits"
    assert predictor["scaleTarget"] == workers


def test_the_image_is_the_dockerfiles_under_the_kustomization_name(planner: dict[str, Any]) -> None:
    kustomization = yaml.safe_load((BASE / "kustomization.yaml").read_text())
    (rule,) = kustomization["images"]
    assert planner["image"] == f"{rule['newName']}:{rule['newTag']}"
    (raw,) = [d for d in load_documents(BASE / "deployment.yaml") if d["kind"] == "Deployment"]
    assert container(raw)["image"] == rule["name"]


def test_the_schema_check_refuses_a_misspelt_field(deployment: dict[str, Any]) -> None:
    broken = yaml.safe_load(yaml.safe_dump(deployment))
    planner = container(broken)
    planner["readinesProbe"] = planner.pop("readinessProbe")
    with pytest.raises(Exception, match="readinesProbe"):
        validate(broken)
