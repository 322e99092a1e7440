"""Opt-in physics modules (HOOMD-style): a scene lists the modules it needs; a module that is not
listed allocates no field and launches no kernel. See `base.PhysicsModule` for the contract."""
from .base import PhysicsModule

__all__ = ["PhysicsModule"]
