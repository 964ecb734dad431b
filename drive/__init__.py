"""drive: the actuators that move a design, the motion in seconds and the torques it takes.

The stage between embody (the solids) and simgen (the models): a catalogue of real actuators
(:mod:`drive.catalogue`), the motion through the task positions as a function of time
(:mod:`drive.trajectory`), the joint torques that motion needs by MuJoCo's inverse dynamics
(:mod:`drive.dynamics`), and the choice of an actuator per joint, repeated until the actuators'
own masses no longer change it (:mod:`drive.assign`). Library code: every function returns its
results; nothing prints or writes files.
"""
