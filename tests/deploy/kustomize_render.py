"""A small kustomize renderer for the kustomizations of deploy/kubernetes, where no kustomize or
kubectl binary is at hand.

It knows exactly what those kustomizations use: ``resources`` (files, or folders holding a
``kustomization.yaml``), ``patches`` with a ``path`` (strategic-merge patches whose target is
the resource of the patch's kind and name) and ``images`` (``name``, ``newName``, ``newTag``
on pod templates' containers). Anything else is refused, so that a new kustomize feature in
an overlay fails here instead of rendering wrong. Strategic merge: maps merge key by key (a
``null`` deletes), the lists below merge element by element on their key (as kustomize orders them: the
patch's elements first, in its order, then the base's others), every other list is replaced
whole. ``tests/deploy/test_kustomize.py`` holds it to
``kubectl kustomize`` where that exists.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

KUSTOMIZATION = "kustomization.yaml"
KNOWN_FIELDS = {"apiVersion", "kind", "resources", "patches", "images"}
# The lists of the core/apps API that strategic merge patches merge on a key (the subset the
# overlays use: the Kubernetes API's patchMergeKey of each field).
MERGE_KEYS = {
    "containers": "name",
    "initContainers": "name",
    "env": "name",
    "volumes": "name",
    "volumeMounts": "mountPath",
    "ports": "containerPort",
}
POD_TEMPLATE_KINDS = {"Deployment", "StatefulSet", "DaemonSet", "ReplicaSet", "Job"}


class KustomizeError(ValueError):
    """A kustomization this renderer does not support, or a patch without a target."""


def load_documents(path: Path) -> list[dict[str, Any]]:
    """The non-empty YAML documents of a file."""
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc]


def strategic_merge(base: Any, patch: Any, field: str | None = None) -> Any:
    """``patch`` merged into a copy of ``base`` (see the module's docstring)."""
    if isinstance(base, dict) and isinstance(patch, dict):
        if any(key.startswith("$") for key in patch):
            raise KustomizeError(f"patch directives are not supported: {sorted(patch)}")
        merged = copy.deepcopy(base)
        for key, value in patch.items():
            if value is None:
                merged.pop(key, None)
            elif key in merged:
                merged[key] = strategic_merge(merged[key], value, key)
            else:
                merged[key] = copy.deepcopy(value)
        return merged
    key = MERGE_KEYS.get(field or "")
    if key and isinstance(base, list) and isinstance(patch, list):
        by_key = {old.get(key): old for old in base}
        patched = {item.get(key) for item in patch}
        merged = [strategic_merge(by_key.get(item.get(key), {}), item) for item in patch]
        return merged + [copy.deepcopy(old) for old in base if old.get(key) not in patched]
    return copy.deepcopy(patch)


def identity(resource: dict[str, Any]) -> tuple[str, str]:
    return resource["kind"], resource["metadata"]["name"]


def _retag(image: str, images: list[dict[str, str]]) -> str:
    name, _, tag = image.partition(":")
    for rule in images:
        if rule["name"] == name:
            name, tag = rule.get("newName", name), rule.get("newTag", tag)
            return f"{name}:{tag}" if tag else name
    return image


def set_images(resources: list[dict[str, Any]], images: list[dict[str, str]]) -> None:
    """Apply an ``images`` list to the pod templates' containers, in place."""
    unknown = [rule for rule in images if set(rule) - {"name", "newName", "newTag"}]
    if unknown:
        raise KustomizeError(f"unsupported images entries: {unknown}")
    for resource in resources:
        if resource["kind"] not in POD_TEMPLATE_KINDS:
            continue
        spec = resource["spec"]["template"]["spec"]
        for container in spec.get("containers", []) + spec.get("initContainers", []):
            container["image"] = _retag(container["image"], images)


def render(directory: Path) -> list[dict[str, Any]]:
    """The resources that ``kustomize build directory`` would give, in the order written."""
    kustomization = yaml.safe_load((directory / KUSTOMIZATION).read_text()) or {}
    unsupported = set(kustomization) - KNOWN_FIELDS
    if unsupported:
        raise KustomizeError(
            f"{directory / KUSTOMIZATION}: unsupported fields {sorted(unsupported)}"
        )
    resources: list[dict[str, Any]] = []
    for entry in kustomization.get("resources", []):
        path = (directory / entry).resolve()
        resources += render(path) if path.is_dir() else load_documents(path)
    for patch_entry in kustomization.get("patches", []):
        if set(patch_entry) != {"path"}:
            raise KustomizeError(f"only `path` patches are supported, not {patch_entry}")
        for patch in load_documents(directory / patch_entry["path"]):
            targets = [i for i, r in enumerate(resources) if identity(r) == identity(patch)]
            if len(targets) != 1:
                raise KustomizeError(f"{patch_entry['path']}: no single target {identity(patch)}")
            resources[targets[0]] = strategic_merge(resources[targets[0]], patch)
    set_images(resources, kustomization.get("images", []))
    return resources
