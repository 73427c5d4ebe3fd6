"""The hybrid object representation M = (E, U): neural SDF -> closed coloured mesh -> per-vertex uncertainty."""
