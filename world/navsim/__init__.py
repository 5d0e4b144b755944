"""Reader of the NAVSIM/OpenScene on-disk format: log pickles, sensor blobs, nuPlan maps, scenes."""
