"""Camera calibration: the cameras' intrinsics, distortion and poses from a wand
wave (two markers a known length apart, single sensor frames) and the L-frame
(known marker coordinates: the world frame).

- ``wand``: wand-wave observations, initialisation (pairwise essential matrices,
  a spanning tree of camera pairs, chained poses, scale from the wand length),
  the convergence checks and the report;
- ``bundle``: bundle adjustment of every camera and wand pose (scipy
  least_squares with a sparse Jacobian);
- ``lframe``: identification of the L-frame's markers among stray points and
  the similarity fit that sets the world frame.

Built on reconstruction/ (camera model, blobs, correspondence, triangulation);
imports numpy, scipy, cv2, common/ and reconstruction/ only.  Units: mm, px, rad.
"""
