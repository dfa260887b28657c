"""A minimal stand-in for the parts of pytorch3d that the official Canonical Policy code imports.

Written for canopy's parity fixture from pytorch3d's documented semantics (PyPI's pytorch3d is
old and does not build here). Only `ops.knn_points` is exercised by tests/parity/make_fixture.py;
the rest exists so that the official modules import, and is written to the documented math
(quaternions real part first, (w, x, y, z); matrices act on column vectors).
"""

__version__ = "0.0.0+canopy-shim"
