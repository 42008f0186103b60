"""The default crossing detector: top layer by plane fit, two bar families, sub-pixel bar axes, 3D ties."""
