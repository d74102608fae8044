"""Physical constants of the DexSinGrasp scene, shared by the tasks and the layout settle check.

Values follow the original implementation (see ``docs/reference_facts.md``): control at
60 Hz with two physics substeps, 8 solver position iterations, 2 mm contact offset and zero rest
offset, friction 1.0 on table and objects, every 1x1 cube at 500 kg/m^3 and the 1x2 / 1x3 boxes
at 1000; the original's hand-body damping is ``ORIGINAL_HAND_BODY_DAMPING``.
"""

SIM_FREQ = 120
CONTROL_FREQ = 60
SOLVER_POSITION_ITERATIONS = 8
SOLVER_VELOCITY_ITERATIONS = 1
CONTACT_OFFSET = 0.002
REST_OFFSET = 0.0

#: Table top height h; every observation subtracts it. The table is a thin 1 x 1 m box below it.
TABLE_HEIGHT = 0.0
TABLE_SIZE = (1.0, 1.0, 0.04)

#: Friction (static and dynamic) of table, objects and hand; restitution 0.
FRICTION = 1.0
#: Density (kg/m^3) of each cuboid piece type, indexed as ``clutter.specs.TYPE_NAMES`` (1x1, 1x2, 1x3).
#: The original loads every 1x1 cube, the target and the 1x1 neighbours alike, as one asset at 500
#: (0.365 kg for 9 cm), and the 1x2 / 1x3 pieces as plain boxes at the simulator's default 1000.
PIECE_DENSITY = (500.0, 1000.0, 1000.0)
TARGET_DENSITY = PIECE_DENSITY[0]
#: Density of every irregular piece. The paper gives none; an average piece (24 x 24 x 8 cm in seven
#: pieces, 658 cm^3) is about a 1x1's volume (729 cm^3), so they get the 1x1's density and weigh no more.
IRREGULAR_DENSITY = PIECE_DENSITY[0]

#: Linear and angular damping (1/s) of every hand body in the original (its Isaac Gym asset options),
#: which PhysX applies to each rigid body as a velocity decay: the same notion as SAPIEN's
#: ``PhysxArticulationLinkComponent.linear_damping`` / ``angular_damping``, which
#: ``action_config={"body_damping": ...}`` sets (on the xArm, on the hand's links only).
ORIGINAL_HAND_BODY_DAMPING = 100.0
#: The hand's body damping by default: none (SAPIEN's link defaults), the hand every shipped policy was
#: made on; the original's value slows the palm about 3x and is left to the one-palm choice.
HAND_BODY_DAMPING = 0.0

#: Goal for the target centre, relative to the table top, and the success radius.
GOAL_POS = (0.0, 0.0, 0.305)
SUCCESS_RADIUS = 0.05
