"""Where bake products live in Blender data (shared by bake, preview and export; no product).

- :mod:`.writer`: the writer protocol every product's storage follows, and the one "is it
  baked?" rule (:func:`~.writer.stores_baked`);
- :mod:`.metadata`: ``obj["prt_bake"]``, one JSON entry per product kind;
- :mod:`.mesh_attributes`: :class:`~.mesh_attributes.AttributeWriter`, the vertex-domain
  writer (vec4 ``FLOAT_COLOR`` attributes of one :class:`core.packing.Layout`) that writes,
  reads, removes and checks the staleness of its own layout only;
- :mod:`.images`: :class:`~.images.ImageWriter`, what the image-backed writers share;
- :mod:`.helpers`: the one helper-mesh + Geometry Nodes copy mechanism for every product;
- :mod:`.owner`: which object stored data belongs to (copies, linked duplicates, renames).

Each product's writer instance is ``WRITER`` in ``addon/products/<kind>/writer.py``.
"""
