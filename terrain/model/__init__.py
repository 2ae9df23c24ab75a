"""Terrain extension network (`TerrainNet`), its loss, metrics and the non-learned baseline."""
