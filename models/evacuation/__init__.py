"""Evacuation scenes: room and airport layouts, and their rasterized grid."""
