"""The closed loop: a MuJoCo exoskeleton behind the control interface, the camera rendered with the
kernels' ray caster, courses, metrics and reports. Nothing imports this package but the
``exocross simulate`` command."""
