"""A built-in synthetic world: a procedural town, a drive through it, a ray-cast camera and LiDAR.

``SimSequence(SimConfig(frames=..., seed=...))`` (in ``sequence``) renders frames on demand and is a
frame source for the detector; ``writer.write_sequence`` writes the KITTI odometry layout;
``groundtruth`` derives loop closures from the poses; ``loopclosure.demo.run_demo`` (``loopclosure demo``) runs the detector on it.
"""
