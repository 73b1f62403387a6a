"""Generic optical motion capture: sensor model, blobs, masks, cameras,
correspondence, triangulation and rigid-body labelling.

Units: millimetres for 3D quantities, pixels for image quantities.
World frame = manipulator base frame (z up). Imports only numpy, scipy, cv2,
OpenEXR and the standard library.
"""
