"""Physical constants of the DexSinGrasp scene, shared by the tasks and the layout settle check.

Values follow the original implementation (see ``docs/reference_facts.md``): control at
60 Hz with two physics substeps, 8 solver position iterations, 2 mm contact offset and zero rest
offset, friction 1.0 on table and objects, target density 500 kg/m^3 and 1000 for the others.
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
TARGET_DENSITY = 500.0
OBSTACLE_DENSITY = 1000.0

#: Goal for the target centre, relative to the table top, and the success radius.
GOAL_POS = (0.0, 0.0, 0.305)
SUCCESS_RADIUS = 0.05
