"""Collision detection, pure NumPy with python-fcl as the reference (thesis 3.2, 3.4.3).

* :mod:`~shared.collision.obb`               oriented bounding boxes, AABB broad phase, 15-axis separating-axis test
* :mod:`~shared.collision.scene`             box, sphere, cylinder, cone and mesh objects, STL/OBJ loaders, narrow phase
* :mod:`~shared.collision.fcl_backend`       python-fcl adapter: the reference the NumPy tests are checked against
* :mod:`~shared.collision.models`            collision models of the robots and instruments, the whole-cell check
* :mod:`~shared.collision.virtual_obstacles` virtual obstacles near the tissue
"""
