"""The MuJoCo twin of the delta robot, belt, devices and bin (issue #8): ``mjcf`` builds it, ``twin`` runs it."""
