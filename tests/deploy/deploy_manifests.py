"""The manifests of deploy/kubernetes as the tests read them, and their schema check.

Every resource is validated with ``kubernetes-validate`` against the strict JSON schemas of
one pinned Kubernetes version (they ship in the package: no network). The KServe
``InferenceService`` is a custom resource those schemas do not know; its predictor is a
Kubernetes ``PodSpec`` plus KServe's own scaling fields, so the pod part is validated as a
``PodSpec`` and the rest against the fields KServe's ``ComponentExtensionSpec`` has.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jsonschema
import kubernetes_validate
import yaml
from kubernetes_validate.utils import schema_contents
from kustomize import load_documents, render
from referencing import Registry, Resource

ROOT = Path(__file__).resolve().parents[2]
KUBERNETES = ROOT / "deploy" / "kubernetes"
BASE = KUBERNETES / "base"
OVERLAYS = sorted(p.parent for p in (KUBERNETES / "overlays").glob("*/kustomization.yaml"))
KSERVE = KUBERNETES / "kserve" / "inferenceservice.yaml"
ADAPTER_CONFIGMAP = KUBERNETES / "prometheus-adapter" / "configmap.yaml"
ADAPTER_VALUES = KUBERNETES / "prometheus-adapter" / "values.yaml"
# The Kubernetes version whose schemas every manifest must satisfy (docs/deploy.md says it).
KUBERNETES_VERSION = "1.31"
SCHEMA_DIR = f"kubernetes-json-schema/v{KUBERNETES_VERSION}.0-local-strict"
# KServe v1beta1 ComponentExtensionSpec: the predictor's fields beside the PodSpec ones, each
# with the JSON type it takes.
KSERVE_EXTENSION_FIELDS = {
    "minReplicas": int,
    "maxReplicas": int,
    "scaleTarget": int,
    "scaleMetric": str,
    "scaleMetricType": str,
    "containerConcurrency": int,
    "timeout": int,
    "canaryTrafficPercent": int,
    "labels": dict,
    "annotations": dict,
    "logger": dict,
    "batcher": dict,
    "deploymentStrategy": dict,
}
KSERVE_SCALE_METRICS = {"cpu", "memory", "concurrency", "rps"}


def kustomizations() -> list[Path]:
    return [BASE, *OVERLAYS]


def rendered(directory: Path = BASE) -> list[dict[str, Any]]:
    """What ``kubectl kustomize directory`` renders (the real kustomize)."""
    return render(directory)


def validate(resource: dict[str, Any]) -> str:
    """Validate against the pinned version's strict schema; returns the version used."""
    return kubernetes_validate.validate(resource, KUBERNETES_VERSION, strict=True)


def validate_as(instance: Any, schema_name: str) -> None:
    """Validate ``instance`` against one type of the pinned strict schemas (``podspec-v1``)."""
    schema = schema_contents(f"{SCHEMA_DIR}/{schema_name}.json", KUBERNETES_VERSION)
    definitions = schema_contents(f"{SCHEMA_DIR}/_definitions.json", KUBERNETES_VERSION)
    registry = Resource.from_contents(definitions) @ (Resource.from_contents(schema) @ Registry())
    jsonschema.Draft202012Validator(schema, registry=registry).validate(instance)


def by_kind(resources: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    """The one resource of ``kind``."""
    found = [r for r in resources if r["kind"] == kind]
    assert len(found) == 1, f"expected one {kind}, found {len(found)}"
    return found[0]


def container(deployment: dict[str, Any], name: str = "planner") -> dict[str, Any]:
    return next(
        c for c in deployment["spec"]["template"]["spec"]["containers"] if c["name"] == name
    )


def env_of(container_spec: dict[str, Any]) -> dict[str, Any]:
    """Name → the entry's ``value``, or its ``valueFrom`` where it has one."""
    return {e["name"]: e.get("value", e.get("valueFrom")) for e in container_spec.get("env", [])}


def kserve() -> dict[str, Any]:
    (service,) = load_documents(KSERVE)
    return service


def adapter_rules() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The adapter rules of the ConfigMap and of the Helm values."""
    (configmap,) = load_documents(ADAPTER_CONFIGMAP)
    from_configmap = yaml.safe_load(configmap["data"]["config.yaml"])["rules"]
    (values,) = load_documents(ADAPTER_VALUES)
    return from_configmap, values["rules"]["custom"]
