"""SLAM integration: visual loops from the HTMap detector become metric constraints in a GTSAM pose graph.

``LoopCloser`` (api) is the object a host SLAM system calls; ``pipeline.run`` is the complete
KISS-ICP + loop closure + pose graph pipeline behind ``loopclosure slam``.
"""
