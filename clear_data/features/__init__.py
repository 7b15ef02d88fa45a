"""Scene features: what the planner's networks see of a scene — a BEV raster from the tables or a frozen
video backbone over the front cameras — as one ``features`` table of token grids (T, D) per scene."""
