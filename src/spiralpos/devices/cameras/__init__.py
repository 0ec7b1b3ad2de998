"""Camera backends: OpenCV capture and replay, GenICam (harvesters)."""
