"""Shipped study files (TOML), installed as the data package ``rcrid.studies``."""
