"""The synthetic RACOON scene: satellite mock-up, lab background and a Kinect v2-like renderer."""
