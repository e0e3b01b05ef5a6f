"""Pictures of maps and calibrations (matplotlib, headless) and Open3D geometry of a node graph."""
