"""Pure numpy core shared by every clothmocap package: the data contract, cameras, subject, kinematics."""
