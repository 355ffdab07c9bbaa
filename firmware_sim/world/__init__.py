"""The world the controller acts on: the youBot's kinematics and the physics of its drives.

``kinematics`` is the model (forward kinematics and the true Jacobian, for the world and for
evaluation only); ``plant`` integrates the nine drives and the mecanum base.
"""
