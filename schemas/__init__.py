"""Declared Arrow schemas of every table, one TOML file per table (read by ``clear_data.tables``)."""
