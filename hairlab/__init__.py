"""hairlab: 3D hair motion capture from synchronised multi-view video of dyed-stripe hair."""

__version__ = "0.1.0"
