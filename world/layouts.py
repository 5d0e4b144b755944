"""The road layouts of the world: the names the synthetic generator builds
(``world/synthetic/roads.py``) and the scenario catalogue labels logs with
(``world/scenarios.py``). A leaf module, so that both read it without importing each other."""

from __future__ import annotations

#: Every road layout, in the order the scenario mix's weights (``--layouts``) and the
#: catalogue's tables use.
LAYOUTS: tuple[str, ...] = ("straight", "curve", "merge", "t_junction", "cross", "roundabout")
