"""Multi-agent evacuation: rooms with threats, exits and airport terminals.

``grid``      the discrete layer: tabular agents on the rasterized scene
``physical``  the same layouts in MuJoCo: range-sensing robots, mocap threats
"""
