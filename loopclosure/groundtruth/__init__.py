"""Ground truth of loop closures: the type and its file formats (``loops``), and loops derived from
trajectories (``poses``). It sits below ``datasets/``, ``sim/`` and ``evaluation/``, which all use it."""
