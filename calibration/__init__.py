"""Calibration of attraction-force models: pair potentials and equivalent surface energies
(Washino et al. 2025, §2.5, §3, Fig. 5, Table 3)."""
from calibration.equivalent import CalibrationError, equivalent_surface_energy  # noqa: F401
from calibration.pair_potential import (PairSystem, equilibrium_overlap, normal_force,  # noqa: F401
                                        pair_system, potential_energy, well_depth)
