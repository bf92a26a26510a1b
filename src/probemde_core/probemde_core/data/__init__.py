"""Datasets on disk: the RGB-D frame format, rendering scenes into it and importing a lab's own pairs."""
