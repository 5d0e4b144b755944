"""Map the top-level folders to the ``artemis.*`` import names (see DESIGN.md, "Layout")."""

from setuptools import find_packages, setup

FOLDERS = {
    "artemis": "artemis",
    "core": "artemis.core",
    "world": "artemis.world",
    "model": "artemis.model",
    "export": "artemis.export",
    "service": "artemis.service",
}

packages: list[str] = []
package_dir: dict[str, str] = {}
for folder, name in FOLDERS.items():
    package_dir[name] = folder
    packages.append(name)
    packages += [f"{name}.{sub}" for sub in find_packages(folder)]

setup(
    packages=packages, package_dir=package_dir, package_data={"artemis.model": ["configs/*.json"]}
)
