"""maskcontrol: controllable text-to-human-motion generation (MaskControl, ICCV 2025)."""

__version__ = "0.1.0"
