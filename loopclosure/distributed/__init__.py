"""Running sweeps and descriptor extraction on a Ray cluster.

Ray is an optional extra (``pip install 'loopclosure[ray]'``): nothing here imports it at module
level, and every entry point calls :func:`session.require_ray` first so that a missing install is
one clear error instead of an ImportError.
"""
