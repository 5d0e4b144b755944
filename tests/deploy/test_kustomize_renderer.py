"""tests/deploy/kustomize_render.py: strategic merge as kustomize does it, the images list, the
refusals, and the same output as ``kubectl kustomize`` where that is installed."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml
from deploy_manifests import kustomizations
from kustomize_render import KustomizeError, render, strategic_merge

KUBECTL = shutil.which("kubectl")
needs_kubectl = pytest.mark.skipif(KUBECTL is None, reason="kubectl is not installed")


def deployment(env: list[dict[str, str]], image: str = "app") -> dict[str, Any]:
    return {
        "apiVersion": "apps/v1",
        "kind": "Deployment",
        "metadata": {"name": "x"},
        "spec": {"template": {"spec": {"containers": [{"name": "c", "image": image, "env": env}]}}},
    }


def write_kustomization(folder: Path, patch_env: list[dict[str, str]], **extra: Any) -> Path:
    base = deployment([{"name": n, "value": v} for n, v in (("A", "1"), ("B", "2"), ("C", "3"))])
    patch = deployment(patch_env)
    del patch["spec"]["template"]["spec"]["containers"][0]["image"]
    (folder / "d.yaml").write_text(yaml.safe_dump(base))
    (folder / "p.yaml").write_text(yaml.safe_dump(patch))
    kustomization = {"resources": ["d.yaml"], "patches": [{"path": "p.yaml"}], **extra}
    (folder / "kustomization.yaml").write_text(yaml.safe_dump(kustomization))
    return folder


PATCH_ENV = [{"name": "B", "value": "20"}, {"name": "D", "value": "4"}]


def kubectl_kustomize(folder: Path) -> list[dict[str, Any]]:
    out = subprocess.run(
        [KUBECTL, "kustomize", str(folder)], capture_output=True, text=True, timeout=120, check=True
    ).stdout
    return [doc for doc in yaml.safe_load_all(out) if doc]


def keyed(resources: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    return {(r["kind"], r["metadata"]["name"]): r for r in resources}


def test_maps_merge_null_deletes_and_unkeyed_lists_are_replaced() -> None:
    base = {"a": {"b": 1, "c": 2}, "args": ["x", "y"], "gone": 1}
    merged = strategic_merge(base, {"a": {"c": 3}, "args": ["z"], "gone": None})
    assert merged == {"a": {"b": 1, "c": 3}, "args": ["z"]}
    assert base["a"]["c"] == 2, "the base is not changed"


def test_keyed_lists_merge_with_the_patch_elements_first(tmp_path: Path) -> None:
    (merged,) = render(write_kustomization(tmp_path, PATCH_ENV))
    env = merged["spec"]["template"]["spec"]["containers"][0]["env"]
    assert [(e["name"], e["value"]) for e in env] == [
        ("B", "20"),
        ("D", "4"),
        ("A", "1"),
        ("C", "3"),
    ]
    assert merged["spec"]["template"]["spec"]["containers"][0]["image"] == "app"


def test_images_retag_pod_template_containers(tmp_path: Path) -> None:
    images = [{"name": "app", "newName": "registry.example/app", "newTag": "v2"}]
    (merged,) = render(write_kustomization(tmp_path, PATCH_ENV, images=images))
    assert merged["spec"]["template"]["spec"]["containers"][0]["image"] == "registry.example/app:v2"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"namePrefix": "x-"}, "unsupported fields"),
        ({"images": [{"name": "app", "digest": "sha256:0"}]}, "unsupported images"),
    ],
)
def test_unsupported_kustomize_features_are_refused(
    tmp_path: Path, extra: dict[str, Any], message: str
) -> None:
    with pytest.raises(KustomizeError, match=message):
        render(write_kustomization(tmp_path, PATCH_ENV, **extra))


def test_a_patch_directive_or_a_patch_without_target_is_refused(tmp_path: Path) -> None:
    with pytest.raises(KustomizeError, match="directives"):
        strategic_merge({"a": 1}, {"$patch": "delete"})
    folder = write_kustomization(tmp_path, PATCH_ENV)
    patch = yaml.safe_load((folder / "p.yaml").read_text())
    patch["metadata"]["name"] = "other"
    (folder / "p.yaml").write_text(yaml.safe_dump(patch))
    with pytest.raises(KustomizeError, match="no single target"):
        render(folder)


@needs_kubectl
def test_kubectl_orders_keyed_lists_the_same_way(tmp_path: Path) -> None:
    folder = write_kustomization(tmp_path, PATCH_ENV)
    assert keyed(kubectl_kustomize(folder)) == keyed(render(folder))


@needs_kubectl
@pytest.mark.parametrize("directory", kustomizations(), ids=lambda p: p.name)
def test_the_shipped_kustomizations_render_as_kubectl_renders_them(directory: Path) -> None:
    assert keyed(kubectl_kustomize(directory)) == keyed(render(directory))
