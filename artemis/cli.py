"""The ``artemis`` command: dispatches each sub-command to the module that owns it.

Sub-command modules are imported lazily, so ``artemis serve`` and ``artemis demo`` never
import torch.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("artemis.demo:main", "the shipped bundle plans the example scene: summary + plot"),
    "forward": (
        "artemis.model.forward_cli:main",
        "PyTorch forward pass of a config with random weights: sizes, plan, routing",
    ),
    "world": ("artemis.world.cli:main", "generate / show synthetic NAVSIM-format data"),
    "cache": ("artemis.model.data.cache_cli:main", "build the training feature cache"),
    "train": ("artemis.model.train:main", "staged (and distributed) training"),
    "export": ("artemis.export.cli:main", "checkpoint -> ONNX bundle"),
    "serve": ("artemis.service.cli:main", "serve a bundle over HTTP"),
    "eval": ("artemis.evaluate:main", "PDMS / EPDMS evaluation of a planner"),
    "sim": ("artemis.sim.cli:main", "closed-loop simulation of a planner: CLS-R / CLS-NR"),
}
#: Reached as ``artemis train dagger``: not listed on its own.
HIDDEN: dict[str, tuple[str, str]] = {
    "dagger": ("artemis.dagger:main", "DAgger with a PDM-Closed teacher (artemis train dagger)"),
}


#: The pip extra each command needs beyond the service's (``serve``; ``plot`` is the SDK's):
#: ``make install`` puts all of them into ``.venv``, ``.venv-serve`` has the service alone.
EXTRAS: dict[str, str] = {
    "demo": "plot",
    "forward": "train",
    "world": "world",
    "cache": "train",
    "train": "train",
    "dagger": "train",
    "export": "train",
    "eval": "train",
    "sim": "train",
}
FIRST_PARTY = ("artemis", "artemis_client")


def missing_dependency(name: str, exc: ModuleNotFoundError) -> str:
    """One line naming the missing module, the extra that has it and how to install it."""
    extra = EXTRAS.get(name, "serve")
    if extra == "plot":
        package, how = "artemis-client[plot]", "`make demo` adds it to .venv-serve"
    else:
        package = f"artemis-planner[{extra}]"
        how = "`make install` sets up .venv with it (then run .venv/bin/artemis)"
    return (
        f"artemis {name}: this environment lacks {exc.name!r}, part of the {package!r} extra: "
        f"{how}, or pip install '{package}'"
    )


def _usage() -> str:
    lines = ["usage: artemis COMMAND [ARGS...]", "", "commands:"]
    lines += [f"  {name:<8} {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in {"-h", "--help"}:
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name == "train" and rest[:1] == ["dagger"]:
        name, rest = "dagger", rest[1:]  # DAgger drives the simulator: an application of its own
    elif name not in COMMANDS:
        print(f"artemis: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, func_name = {**COMMANDS, **HIDDEN}[name][0].split(":")
    try:
        module = importlib.import_module(module_name)
        return int(getattr(module, func_name)(rest) or 0)
    except ModuleNotFoundError as exc:
        if (exc.name or "").partition(".")[0] in FIRST_PARTY:
            raise  # a broken install of this package, not a missing extra
        print(missing_dependency(name, exc), file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
