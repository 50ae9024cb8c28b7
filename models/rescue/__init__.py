"""Rescue city: the procedural city of buildings, roads, hydrants and refuges."""
