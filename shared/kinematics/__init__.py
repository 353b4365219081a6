"""The kinematics core, pure NumPy, SI units (thesis 3.1.3, 3.3, A.1-A.5).

* :mod:`~shared.kinematics.transforms`  rigid transforms, Euler conventions, quaternions, slerp
* :mod:`~shared.kinematics.robots`      modified-DH FK, analytic and batch IK (MELFA RV-6SL, KUKA KR6/2, RX90)
* :mod:`~shared.kinematics.trocar`      port (trocar) kinematics of the instruments, stylus mapping, gripper
* :mod:`~shared.kinematics.chain`       the whole arm: instrument pose -> robot and instrument joints
* :mod:`~shared.kinematics.port_motion` instrument poses between two poses, turning about the port
* :mod:`~shared.kinematics.phantom`     PHANToM FK/IK (upside-down mounting) and servo force generation
* :mod:`~shared.kinematics.forces`      strain-gauge forces to the basis and PHANToM frames, tare
* :mod:`~shared.kinematics.calibration` basis/robot frames, mounting error model, eccentricity
"""
