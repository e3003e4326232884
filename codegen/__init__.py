"""Discretization and C / FMU emission for rcrid controllers and plants."""
