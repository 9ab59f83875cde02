"""One module per file the stages write and read (like libvips' foreign/): each knows its own
layout, names and checks, and nothing of the stages.

* ``particles``: the remap stage's ``{snap}.particles`` folder and every frame's meta.json;
* ``maps``: the raster stage's float maps (OpenEXR), channels ``PartType<p>.<field>``;
* ``layers``: the colormap stage's ``{snap}.layers`` folder (16-bit RGBA planes);
* ``png``: 8/16-bit PNG frames and tiles (streamed encoder, libdeflate decoder);
* ``oiio``: OpenImageIO, under maps and the other image formats (TIFF, JPEG).

The snapshot formats (GADGET, HDF5) are pipeline/snapshot/ (``snapshot/formats.py``).
"""
