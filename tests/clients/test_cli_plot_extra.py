"""``artemis-client plan --plot`` without the plot extra: a clear message before any request."""

from __future__ import annotations

import sys

from artemis_client.cli import PLOT_EXTRA_MISSING, main


def test_plot_without_matplotlib_says_which_extra(monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # find_spec: not installed
    # Port 9 (discard) on loopback: were the request sent, it would fail differently.
    code = main(
        ["plan", "--url", "http://127.0.0.1:9", "--folder", "examples/scene", "--plot", "x.png"]
    )
    assert code == 2
    assert capsys.readouterr().err.strip() == PLOT_EXTRA_MISSING
