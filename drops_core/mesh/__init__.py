"""The 4D result as a content-tool asset: a triangle mesh of the object animated by the fitted motion.

Modules, one concern each: ``axes`` (drops world → glTF / USD axes, +Y up, metres), ``extract`` (the mesh: the
pre-scan mesh, or a TSDF fusion of the canonical model's rendered depth + marching cubes), ``skinning`` (vertices
follow blends of the Gaussians' rigid motions), ``gltf`` (``animated.glb``: morph targets keyed per frame),
``usd`` (``animated.usdc``: time-sampled mesh points and Gaussians as ``UsdGeomPoints``), ``raster`` (a small
software renderer for the report's stills) and ``animated`` (the export of both files, with size bounds).
"""
