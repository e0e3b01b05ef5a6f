"""Synthetic scenes and sensors: the demo room rendered as RGB-D views, and the Kinect-like
depth noise model."""
