"""Particle shapes: sphere and superquadric (volume, volume-equivalent radius)."""
