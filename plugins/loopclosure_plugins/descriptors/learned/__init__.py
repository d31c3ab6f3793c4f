"""Learned global descriptors (DIP-VAE, NetVLAD, GeM, LoST): models, their training and their weights files.

Every module here imports torch; ``descriptors/__init__.py`` imports them only when a plugin is chosen.
"""
