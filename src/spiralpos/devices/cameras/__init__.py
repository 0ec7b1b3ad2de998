"""Camera backends: OpenCV capture and image-folder replay, GenICam (harvesters)."""

from .opencv import PLANES, ImageFolderCamera, OpenCVCamera, extract_plane

__all__ = ["PLANES", "OpenCVCamera", "ImageFolderCamera", "extract_plane"]
