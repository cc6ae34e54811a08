"""m3p2i-aip: Active Inference planning and Multi-Modal MPPI control on MuJoCo."""

__version__ = "0.1.0"

__all__ = ["__version__"]
