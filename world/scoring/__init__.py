"""PDMS (NAVSIM v1.1) and EPDMS (v2) scoring, the PDM-Closed reference planner and baselines.

Torch-free: numpy, scipy and shapely only. The algorithms follow the official NAVSIM devkit
(``evaluate/pdm_score.py``, ``pdm_scorer.py``, ``pdm_planner``); the fixture tests/fixtures/navsim-micro pins the numbers.
"""
