# The wind force of the cloth draping step: the external force that swings the free part of a
# garment away from its rest drape (paper: "wind force"). The draping step rotates the free
# vertices about the fixed points by `force` radians towards `direction`.

# Direction the wind blows in, world frame (REP 103: x forward, y left, z up).
# Unit length; the zero vector means "no wind" and then force must be 0.
geometry_msgs/Vector3 direction

# Strength of the wind, expressed as the draping rotation angle it causes, rad.
# 0 = no wind; >= 0; values above pi/2 are not physical for a hanging garment.
float64 force
