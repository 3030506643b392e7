"""The object: surfaces with positions, normals, principal frames and curvature.

``surface`` (the :class:`Surface` interface and :class:`SurfacePoint`), ``analytic``
(sphere, ellipsoid, cylinders) and ``mesh`` (triangle meshes through trimesh). This
layer imports only :mod:`dexqp.errors` and numpy/scipy/trimesh.
"""
