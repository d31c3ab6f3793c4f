"""Default weights of the learned descriptors (data files, made with ``loopclosure train``)."""
