"""Evaluation and analysis: ground truth, the HTMap/iBoW-LCD metrics, sweeps, and the study's plots.

Modules: ``groundtruth`` (readers/writers, ``load_ground_truth``), ``poses`` (ground truth from
trajectories), ``metrics`` (precision/recall with a margin, PR curve, FPLC), ``runs`` (a run
folder and its ``eval.json``), ``analysis``/``report`` (continuity, distinctiveness, t-SNE),
``plots``, ``grid``/``sweep`` (parameter sweeps), ``oracle`` and ``timing``.
"""
