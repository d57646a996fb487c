"""sldseg's method: Scale-Like Discs, pose selection, connectivity graphs and segmentation.

Pure functions over numpy arrays; nothing here imports viser or any web code.
"""
