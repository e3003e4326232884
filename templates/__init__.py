"""Jinja templates for C sources, the FMI layer and XML descriptions."""
