"""napari plugin for hairlab.

The logic lives in :mod:`hairlab`; this package converts between hairlab
tables and napari layer data (:mod:`napari_hairlab.convert`, pure functions
with inverses) and contributes a reader for session folders.
"""

__version__ = "0.1.0"
