"""The synthetic RACOON scene: the target library, its motion, the lab and a Kinect v2-like renderer."""
