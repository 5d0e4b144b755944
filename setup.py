"""Map the top-level folders to the ``artemis.*`` import names (core/ -> artemis.core, ...)."""

import warnings

from setuptools import find_packages, setup

FOLDERS = {
    "artemis": "artemis",
    "core": "artemis.core",
    "world": "artemis.world",
    "model": "artemis.model",
    "export": "artemis.export",
    "service": "artemis.service",
    "sim": "artemis.sim",
    "navsim_agent": "artemis.navsim_agent",
}

# An editable install of this mapping uses setuptools' import finder, which notes that a
# folder named like the package in the working directory may shadow it. Here the folder
# artemis/ *is* the package (the finder adds artemis.core, ... to it), so the note is noise.
warnings.filterwarnings("ignore", message="Editable installation", module="setuptools")

packages: list[str] = []
package_dir: dict[str, str] = {}
for folder, name in FOLDERS.items():
    package_dir[name] = folder
    packages.append(name)
    packages += [f"{name}.{sub}" for sub in find_packages(folder)]

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={
        "artemis.model": ["configs/*.json"],
        "artemis.navsim_agent.config.agent": ["*.yaml"],
    },
)
