"""Tangential laws (one per file): spring_history.py, a tangential spring with history and the Coulomb limit."""
