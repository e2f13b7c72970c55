"""Damping laws (one per file): tsuji.py, viscous normal and tangential damping from the restitution coefficient."""
