"""Analysis of beds (paper §4): packing-fraction profile, bed, coordination, clusters, run report."""
from jaxdem.analysis.bed import bed_mask  # noqa: F401
from jaxdem.analysis.clusters import cluster_size_distribution, cluster_sizes, connected_components  # noqa: F401
from jaxdem.analysis.coordination import coordination_histogram, coordination_numbers, touching_pairs  # noqa: F401
from jaxdem.analysis.packing_profile import bed_average, bed_height, packing_profile  # noqa: F401
