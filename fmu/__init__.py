"""tvude.fmu: the plant as an FMI 2.0 co-simulation FMU (wrapper C, model description, packager)."""
