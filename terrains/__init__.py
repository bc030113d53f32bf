"""Terrain builders: stairs made of boxes, and (later) terrains reconstructed from scans."""
