"""Geometry and numeric constants shared by the whole core (one place, named, explained)."""

import math

# Matterport3D panoramas are discretised into 3 elevation rows x 12 heading steps.
NUM_HEADINGS = 12
NUM_ELEVATIONS = 3
NUM_VIEWS = NUM_HEADINGS * NUM_ELEVATIONS  # 36 views per viewpoint
HEADING_STEP = 2.0 * math.pi / NUM_HEADINGS  # 30 degrees between heading columns
ELEVATION_STEP = math.radians(30.0)  # rows at -30, 0, +30 degrees
# Elevation of view row r is (r - ELEVATION_ROW_OFFSET) * ELEVATION_STEP (row 1 is level).
ELEVATION_ROW_OFFSET = 1

# Two path lengths closer than this (metres) are the same shortest-path length: MP3D
# lengths are Euclidean floats, so d(c,P) + w(P,M) == d(c,M) must be tested with a tolerance.
PATH_LENGTH_ATOL = 1e-6
PATH_LENGTH_RTOL = 1e-9
# Shorter edges (e.g. two co-located nodes) would make "strictly farther" ambiguous under
# that tolerance, and so the shortest-path DAG ill-defined: reject them at load time.
MIN_EDGE_LENGTH = 1e-4

# One storey in height (the agent's floor cue, the scorer's same-floor / other-floor slices):
# Matterport3D storeys are ~2.5-3.5 m apart, the synthetic houses' exactly 3 m.
STOREY_M = 3.0

# REVERIE / SOON scoring facts.
SOON_SUCCESS_RADIUS_M = 3.0  # SOON / R2R: success when the final node is within 3 m
REVERIE_MAX_STEPS = 15  # the agent's decision budget on REVERIE
SOON_MAX_STEPS = 20  # ... and on SOON

# Default decay of the ground-truth Q-feature (paper: gamma = 0.5 works best).
DEFAULT_GAMMA = 0.5
DEFAULT_SAMPLES = 64  # random-policy Q-features: rollouts per edge, a Monte-Carlo standard error of ~1/8 of R's spread
# Where an agent's Q-features come from: its Q-model, the ground truth (an upper bound),
# the observed node features (FE without the Q-model), or nowhere (history-only).
Q_SOURCE_KINDS = ("model", "gt", "observed", "none")
DATA_SOURCES = ("synthetic", "reverie")  # where training and evaluation episodes come from: procedural houses or a REVERIE-layout folder

# The agent model's index conventions and feature sizes (models, agent runtime, losses).
STOP_SLOT = 0  # index of [stop] on every global-graph axis and on LE's local axis
IGNORE_INDEX = -100  # target ignored by the losses (F.cross_entropy's default ignore_index)
# Angle features of a view, candidate or object: sin/cos heading, sin/cos elevation
# (relative to the agent's current heading) and a box size (0 for views and candidates).
ANGLE_DIM = 5
# A move's orientation for the Q-model: sin/cos heading, sin/cos elevation (geometry.angle_features).
MOVE_ANGLE_DIM = 4
# Position feature of a graph node seen from the current node: sin/cos relative heading,
# sin/cos relative elevation, straight-line distance / 30, graph distance / 30, hops / 10.
POS_DIM = 7
POS_SIN_ELEVATION, POS_EUCLIDEAN = 2, 4  # the columns a node's height above the current node is read from
DIST_SCALE_M = 30.0  # DUET's position feature: distances / 30 m
NO_SCORE = float("-inf")  # a slot a branch does not score (as the model's masked logits)
