"""The control stack that runs the plugins: the mode organizer and planning stack
(locomotion), the 500 Hz running controller and the swing-foot trajectories."""
