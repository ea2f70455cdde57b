"""The domain library: messages, SE(3), the camera model, TUM files, metrics and the TSDF volume.

Nodes import it; it imports no node, so each piece can be used and tested on its own.
"""
