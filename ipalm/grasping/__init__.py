"""Grasp proposals from depth views for a parallel-jaw gripper (the ``grasp`` extra).

* ``ipalm.grasping.o3d``: ``open3d()``, Open3D imported after preloading libusb;
* ``ipalm.grasping.cloud``: ``build_cloud(frames)`` -> ``ObjectCloud`` (table removal,
  clustering, normals towards the cameras, the views kept for free-space tests);
* ``ipalm.grasping.candidates``: ``sample_candidates(cloud)`` -> ``GraspCandidates``
  (GPD-like antipodal sampling with collision, table and unseen-space checks), the object
  properties a proposal assumes and ``required_grip_force``;
* ``ipalm.grasping.scoring``: ``GeometricScorer``, ``RandomScorer``, the ``Scorer`` protocol,
  ``rank``, ``closing_region_points`` (input of a learned scorer) and ``propose`` (all of the
  above in one call);
* ``ipalm.grasping.execute``: ``execute(scene, body, candidate, grip_force=...)`` in the
  simulated lab (imports pybullet, so it is not imported here);
* ``ipalm.grasping.labfiles`` and ``ipalm.grasping.labproposals``: a lab's own depth, mask,
  intrinsics, pose and point-cloud files read and checked, and ``propose_from_files``
  (``proposeGrasps``, ``ipalm grasp propose --depth``).

Every step takes its gripper from the registry (``GripperGeometry.from_spec``,
``pipeline.registered_gripper``).

See ``docs/grasping.md``.
"""

import sys

# ipalm runs torch on the CPU only. torch's optimizers probe for triton (through torch._dynamo),
# and importing triton crashed the test process (SIGSEGV) once other native libraries were
# loaded: hide it before any module of this package imports torch, so the probe finds none.
sys.modules.setdefault("triton", None)  # type: ignore[arg-type]

from ipalm.grasping.candidates import (  # noqa: E402
    Candidate,
    GraspCandidates,
    GripperGeometry,
    ObjectProperties,
    SamplerConfig,
    friction_cone_half_angle,
    grip_force_for,
    required_grip_force,
    sample_candidates,
)
from ipalm.grasping.cloud import (  # noqa: E402
    CloudConfig,
    ObjectCloud,
    View,
    build_cloud,
    cloud_from_points,
    cloud_from_scan,
)
from ipalm.grasping.scoring import (  # noqa: E402
    GeometricScorer,
    GeometricWeights,
    GraspProposal,
    RandomScorer,
    Scorer,
    ScoringContext,
    closing_region_batch,
    closing_region_points,
    propose,
    propose_cloud,
    rank,
)

__all__ = [
    "Candidate",
    "CloudConfig",
    "GeometricScorer",
    "GeometricWeights",
    "GraspCandidates",
    "GraspProposal",
    "GripperGeometry",
    "ObjectCloud",
    "ObjectProperties",
    "RandomScorer",
    "SamplerConfig",
    "Scorer",
    "ScoringContext",
    "View",
    "build_cloud",
    "closing_region_batch",
    "closing_region_points",
    "cloud_from_points",
    "cloud_from_scan",
    "friction_cone_half_angle",
    "grip_force_for",
    "propose",
    "propose_cloud",
    "rank",
    "required_grip_force",
    "sample_candidates",
]
