"""The station: scenario configuration (YAML), the simulated station, drivers."""
