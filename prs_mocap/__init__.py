"""PRS-Mocap: a virtual optical motion-capture laboratory for the kinematic
calibration of 3-PRS parallel manipulators.

One import namespace; each subpackage is one folder of the repository with one job
(docs/architecture.md, "Layout"):

- ``prs_mocap.cli``, ``prs_mocap.stages``: the ``prs-mocap`` command and its stages;
- ``prs_mocap.rig``: the 3-PRS model (scene, geometry, kinematics, markers, schedules);
- ``prs_mocap.blender``: the scripts that run inside Blender (never imported here);
- ``prs_mocap.lab``: the render side's orchestration (jobs, renderers, truth);
- ``prs_mocap.cameras``: the camera model and its wand + L-frame calibration;
- ``prs_mocap.reconstruction``: blobs, correspondence, triangulation, labelling;
- ``prs_mocap.calibration``: Phases I-III and the maximum-likelihood identification;
- ``prs_mocap.planning``: predicted accuracy, plan design, reach over the spec;
- ``prs_mocap.studies``: Monte Carlo studies on Dask;
- ``prs_mocap.formats``: C3D in and out, exports for other tools;
- ``prs_mocap.reports``: evaluation against truth, the run and study reports;
- ``prs_mocap.common``: errors, atomic writes, run-directory paths, geometry.
"""

__version__ = "0.1.0"
