"""Strands and hair cards to files a DCC tool or game engine opens; one module per format.

- :mod:`~hairlab.export.usd` (:func:`write_usd`): USD (``.usda`` text or ``.usdc``
  binary, via usd-core) with time-sampled ``BasisCurves`` per strand kind (pinned
  catmullRom, so every curve runs from root to tip, widths tapering like the cards)
  and a time-sampled ``Mesh`` of the hair cards; Z up, metres,
  ``timeCodesPerSecond`` = the capture's frame rate.
- :mod:`~hairlab.export.gltf` (:func:`write_gltf`): glTF 2.0 binary (``.glb``, via
  pygltflib): the cards as one skinned mesh with a textured material, one joint chain
  per card, animated by translation and rotation channels.
- :mod:`~hairlab.export.alembic` (:func:`write_alembic`): an Alembic groom (``.abc``,
  via alembic3d) following Epic's "Alembic for Grooms" specification, for Unreal
  Engine's groom importer (an animated file is a Groom Cache).
- :mod:`~hairlab.export.table` (:func:`write_strands_csv`): the STRANDS table as CSV.

Each writer goes through a temporary file and a rename, so a failure leaves no
half-written file behind.
"""

from .alembic import read_alembic, write_alembic
from .gltf import gltf_skinned_positions, write_gltf
from .table import write_strands_csv
from .usd import evaluate_basis_curve, read_usd_summary, write_usd

__all__ = ["write_usd", "write_gltf", "write_alembic", "write_strands_csv", "read_usd_summary", "read_alembic",
           "gltf_skinned_positions", "evaluate_basis_curve"]
