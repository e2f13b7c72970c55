"""Analysis of beds: packing-fraction profile, bed average (paper §4)."""
from jaxdem.analysis.packing_profile import bed_average, bed_height, packing_profile  # noqa: F401
