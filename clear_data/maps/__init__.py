"""nuPlan maps: GeoPackage reading (ingest) and the map API the PDM stages query."""
