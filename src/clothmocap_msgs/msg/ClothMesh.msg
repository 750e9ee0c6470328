# The draped garment (a skirt or shorts) at one instant: a triangle mesh in the world frame,
# which of its vertices are fixed points (attached to the body) and which hang free, and the
# wind that was acting on it in the draping step.
#
# Array-length rules: len(vertex_state) == len(vertices); every index in triangles[i].vertex_indices
# is < len(vertices). An empty mesh (no vertices, no triangles) means "no garment".

# header.stamp: the camera frame time the drape was computed for.
# header.frame_id: the frame of vertices, normally 'world'.
std_msgs/Header header

# Garment type.
uint8 GARMENT_NONE=0
uint8 GARMENT_SKIRT=1
uint8 GARMENT_SHORTS=2
# One of the GARMENT_* constants.
uint8 garment_type

# Vertex positions, m, in header.frame_id.
geometry_msgs/Point[] vertices

# Triangles as triples of indices into vertices, counter-clockwise seen from outside the cloth
# (outward normals).
shape_msgs/MeshTriangle[] triangles

# Per-vertex state.
# VERTEX_FREE: the vertex hangs free and is moved by the draping step (gravity, wind).
# VERTEX_FIXED: a fixed point, attached to the body (waistband, leg openings of shorts on the
# thigh) and moved rigidly with the skeleton.
uint8 VERTEX_FREE=0
uint8 VERTEX_FIXED=1
# One of the VERTEX_* constants per vertex; same length as vertices.
uint8[] vertex_state

# The wind acting on the garment in this drape (world frame).
Wind wind
