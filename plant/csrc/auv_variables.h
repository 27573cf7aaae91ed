/* The one table of the model's variables. The FMU's modelDescription.xml is generated from it
 * (mapless.plant.fmu reads it through auv_variable_*()), the FMI getters and setters and the
 * batch path address variables through it, and auv_set_defaults() takes its start values.
 *
 * PREAL(vr, name, causality, description, unit, start, min, max, lvalue)   parameters and inputs
 * PINT / PBOOL(vr, name, causality, description, start, lvalue)
 * PSTR(vr, name, description)                                    the obstacle string
 * OREAL(vr, name, description, unit, lvalue) / OBOOL(vr, name, description, lvalue)  outputs
 *
 * min and max are the FMI attributes (inclusive; AUV_NO_MIN / AUV_NO_MAX: unbounded): a value
 * outside them is refused by the setters, so a surge_cmd of -1 cannot ask for five times the
 * paper's reverse thrust.
 *
 * Sources and calibration of every default: docs/plant.md.
 */
#ifndef MAPLESS_AUV_VARIABLES_H
#define MAPLESS_AUV_VARIABLES_H

#include <math.h>

#define AUV_NO_MIN (-HUGE_VAL)
#define AUV_NO_MAX HUGE_VAL

#define AUV_IGNORE_STRING(vr, name, desc)
#define AUV_IGNORE_OUTPUT_REAL(vr, name, desc, unit, lvalue)
#define AUV_IGNORE_OUTPUT_BOOL(vr, name, desc, lvalue)

#define AUV_VARIABLES(PREAL, PINT, PBOOL, PSTR, OREAL, OBOOL) \
    PREAL(1, "surge_cmd", "input", "normalised surge force command, [-0.2, 1] of 2 thrust_max", "1", 0.0, -0.2, 1.0, m->in.surge_cmd) \
    PREAL(2, "yaw_cmd", "input", "normalised yaw moment command, [-1, 1] of 2 thrust_max prop_offset", "1", 0.0, -1.0, 1.0, m->in.yaw_cmd) \
    PREAL(3, "current_north", "input", "water current, north component (earth frame)", "m/s", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->in.current_north) \
    PREAL(4, "current_east", "input", "water current, east component (earth frame)", "m/s", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->in.current_east) \
    PREAL(5, "target_north", "input", "active target centre, north", "m", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->in.target_north) \
    PREAL(6, "target_east", "input", "active target centre, east", "m", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->in.target_east) \
    PREAL(7, "target_radius", "input", "active target radius (0: no active target)", "m", 0.0, 0.0, AUV_NO_MAX, m->in.target_radius) \
    OREAL(100, "north", "true position north", "m", m->out.north) \
    OREAL(101, "east", "true position east", "m", m->out.east) \
    OREAL(102, "psi", "true heading, clockwise from north", "rad", m->out.psi) \
    OREAL(103, "u", "true surge velocity over ground (body frame)", "m/s", m->out.u) \
    OREAL(104, "v", "true sway velocity over ground (body frame)", "m/s", m->out.v) \
    OREAL(105, "r", "true yaw rate", "rad/s", m->out.r) \
    OREAL(106, "ins_north", "INS measured position north", "m", m->out.ins_north) \
    OREAL(107, "ins_east", "INS measured position east", "m", m->out.ins_east) \
    OREAL(108, "ins_psi", "INS measured heading", "rad", m->out.ins_psi) \
    OREAL(109, "ins_u", "INS measured surge velocity", "m/s", m->out.ins_u) \
    OREAL(110, "ins_v", "INS measured sway velocity", "m/s", m->out.ins_v) \
    OREAL(111, "ins_r", "INS measured yaw rate", "rad/s", m->out.ins_r) \
    OREAL(112, "sonar_range[1]", "range of sonar 1 (held between 2 Hz samples)", "m", m->out.sonar_range[0]) \
    OREAL(113, "sonar_range[2]", "range of sonar 2 (held between 2 Hz samples)", "m", m->out.sonar_range[1]) \
    OREAL(114, "sonar_range[3]", "range of sonar 3 (held between 2 Hz samples)", "m", m->out.sonar_range[2]) \
    OREAL(115, "sonar_range[4]", "range of sonar 4 (held between 2 Hz samples)", "m", m->out.sonar_range[3]) \
    OREAL(116, "sonar_range[5]", "range of sonar 5 (held between 2 Hz samples)", "m", m->out.sonar_range[4]) \
    OREAL(117, "sonar_range[6]", "range of sonar 6 (held between 2 Hz samples)", "m", m->out.sonar_range[5]) \
    OREAL(118, "sonar_range[7]", "range of sonar 7 (held between 2 Hz samples)", "m", m->out.sonar_range[6]) \
    OREAL(119, "sonar_range[8]", "range of sonar 8 (held between 2 Hz samples)", "m", m->out.sonar_range[7]) \
    OREAL(120, "sonar_range[9]", "range of sonar 9 (held between 2 Hz samples)", "m", m->out.sonar_range[8]) \
    OREAL(121, "sonar_range[10]", "range of sonar 10 (held between 2 Hz samples)", "m", m->out.sonar_range[9]) \
    OBOOL(122, "collided", "safety shell has touched an obstacle or wall (latched)", m->out.collided) \
    OBOOL(123, "target_reached", "hull has overlapped the active target (latched until the target changes)", m->out.target_reached) \
    OREAL(124, "thrust_port", "applied port propeller force", "N", m->out.thrust_port) \
    OREAL(125, "thrust_starboard", "applied starboard propeller force", "N", m->out.thrust_starboard) \
    OREAL(126, "clearance", "distance from hull to the nearest obstacle or wall now", "m", m->out.clearance) \
    OREAL(127, "min_clearance", "smallest clearance since initialisation", "m", m->out.min_clearance) \
    PREAL(200, "mass", "parameter", "rigid-body mass m, Eq. (5)", "kg", 45.0, 0.0, AUV_NO_MAX, m->p.mass) \
    PREAL(201, "Iz", "parameter", "yaw moment of inertia I_z, Eq. (5)", "kg.m2", 6.14, 0.0, AUV_NO_MAX, m->p.Iz) \
    PREAL(202, "X_udot", "parameter", "added mass X_udot, Eq. (4)", "kg", -1.37, AUV_NO_MIN, AUV_NO_MAX, m->p.X_udot) \
    PREAL(203, "Y_vdot", "parameter", "added mass Y_vdot, Eq. (4)", "kg", -52.4, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_vdot) \
    PREAL(204, "Y_rdot", "parameter", "added mass Y_rdot = N_vdot, Eq. (4)", "kg.m", 3.13, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_rdot) \
    PREAL(205, "N_rdot", "parameter", "added inertia N_rdot, Eq. (4)", "kg.m2", -8.68, AUV_NO_MIN, AUV_NO_MAX, m->p.N_rdot) \
    PREAL(206, "X_u", "parameter", "linear damping X_u, Eq. (8)", "kg/s", -9.8, AUV_NO_MIN, AUV_NO_MAX, m->p.X_u) \
    PREAL(207, "Y_v", "parameter", "linear damping Y_v, Eq. (8)", "kg/s", -60.0, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_v) \
    PREAL(208, "Y_r", "parameter", "linear damping Y_r, Eq. (8)", "kg.m/s", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_r) \
    PREAL(209, "N_v", "parameter", "linear damping N_v, Eq. (8)", "kg.m/s", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_v) \
    PREAL(210, "N_r", "parameter", "linear damping N_r, Eq. (8)", "kg.m2/s", -40.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_r) \
    PREAL(211, "X_uu", "parameter", "quadratic damping X_|u|u, Eq. (9)", "kg/m", -44.1, AUV_NO_MIN, AUV_NO_MAX, m->p.X_uu) \
    PREAL(212, "Y_vv", "parameter", "quadratic damping Y_|v|v, Eq. (9)", "kg/m", -1762.0, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_vv) \
    PREAL(213, "Y_rv", "parameter", "quadratic damping Y_|r|v, Eq. (9)", "kg", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_rv) \
    PREAL(214, "Y_vr", "parameter", "quadratic damping Y_|v|r, Eq. (9)", "kg", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_vr) \
    PREAL(215, "Y_rr", "parameter", "quadratic damping Y_|r|r, Eq. (9)", "kg.m", 1.02, AUV_NO_MIN, AUV_NO_MAX, m->p.Y_rr) \
    PREAL(216, "N_vv", "parameter", "quadratic damping N_|v|v, Eq. (9)", "kg", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_vv) \
    PREAL(217, "N_rv", "parameter", "quadratic damping N_|r|v, Eq. (9)", "kg.m", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_rv) \
    PREAL(218, "N_vr", "parameter", "quadratic damping N_|v|r, Eq. (9)", "kg.m", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_vr) \
    PREAL(219, "N_rr", "parameter", "quadratic damping N_|r|r, Eq. (9)", "kg.m2", -980.0, AUV_NO_MIN, AUV_NO_MAX, m->p.N_rr) \
    PREAL(220, "thrust_max", "parameter", "force limit of each propeller (10 kgf)", "N", 98.0665, 0.0, AUV_NO_MAX, m->p.thrust_max) \
    PREAL(221, "prop_offset", "parameter", "propeller distance from the centreline", "m", 0.2, 0.0, AUV_NO_MAX, m->p.prop_offset) \
    PREAL(222, "length", "parameter", "hull length", "m", 1.46, 0.0, AUV_NO_MAX, m->p.length) \
    PREAL(223, "hull_radius", "parameter", "hull capsule radius", "m", 0.105, 0.0, AUV_NO_MAX, m->p.hull_radius) \
    PREAL(224, "shell_radius", "parameter", "safety shell capsule radius", "m", 0.5, 0.0, AUV_NO_MAX, m->p.shell_radius) \
    PREAL(225, "sonar_range_max", "parameter", "sonar range", "m", 20.0, 0.0, AUV_NO_MAX, m->p.sonar_range_max) \
    PREAL(226, "sonar_x", "parameter", "sonar mount, body x from the centre of gravity", "m", 0.6, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_x) \
    PREAL(227, "sonar_period", "parameter", "sonar sample period (2 Hz)", "s", 0.5, 0.0, AUV_NO_MAX, m->p.sonar_period) \
    PREAL(228, "sonar_noise_std", "parameter", "sonar range noise, one standard deviation", "m", 0.0, 0.0, AUV_NO_MAX, m->p.sonar_noise_std) \
    PREAL(229, "sonar_dropout", "parameter", "probability that a sample returns no echo (max range)", "1", 0.0, 0.0, 1.0, m->p.sonar_dropout) \
    PREAL(230, "sonar_bearing_deg[1]", "parameter", "bearing of sonar 1 from the bow, clockwise", "deg", -90.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[0]) \
    PREAL(231, "sonar_bearing_deg[2]", "parameter", "bearing of sonar 2 from the bow, clockwise", "deg", -70.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[1]) \
    PREAL(232, "sonar_bearing_deg[3]", "parameter", "bearing of sonar 3 from the bow, clockwise", "deg", -50.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[2]) \
    PREAL(233, "sonar_bearing_deg[4]", "parameter", "bearing of sonar 4 from the bow, clockwise", "deg", -30.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[3]) \
    PREAL(234, "sonar_bearing_deg[5]", "parameter", "bearing of sonar 5 from the bow, clockwise", "deg", -10.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[4]) \
    PREAL(235, "sonar_bearing_deg[6]", "parameter", "bearing of sonar 6 from the bow, clockwise", "deg", 10.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[5]) \
    PREAL(236, "sonar_bearing_deg[7]", "parameter", "bearing of sonar 7 from the bow, clockwise", "deg", 30.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[6]) \
    PREAL(237, "sonar_bearing_deg[8]", "parameter", "bearing of sonar 8 from the bow, clockwise", "deg", 50.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[7]) \
    PREAL(238, "sonar_bearing_deg[9]", "parameter", "bearing of sonar 9 from the bow, clockwise", "deg", 70.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[8]) \
    PREAL(239, "sonar_bearing_deg[10]", "parameter", "bearing of sonar 10 from the bow, clockwise", "deg", 90.0, AUV_NO_MIN, AUV_NO_MAX, m->p.sonar_bearing_deg[9]) \
    PREAL(240, "sonar_width_deg[1]", "parameter", "full cone width of sonar 1", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[0]) \
    PREAL(241, "sonar_width_deg[2]", "parameter", "full cone width of sonar 2", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[1]) \
    PREAL(242, "sonar_width_deg[3]", "parameter", "full cone width of sonar 3", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[2]) \
    PREAL(243, "sonar_width_deg[4]", "parameter", "full cone width of sonar 4", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[3]) \
    PREAL(244, "sonar_width_deg[5]", "parameter", "full cone width of sonar 5", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[4]) \
    PREAL(245, "sonar_width_deg[6]", "parameter", "full cone width of sonar 6", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[5]) \
    PREAL(246, "sonar_width_deg[7]", "parameter", "full cone width of sonar 7", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[6]) \
    PREAL(247, "sonar_width_deg[8]", "parameter", "full cone width of sonar 8", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[7]) \
    PREAL(248, "sonar_width_deg[9]", "parameter", "full cone width of sonar 9", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[8]) \
    PREAL(249, "sonar_width_deg[10]", "parameter", "full cone width of sonar 10", "deg", 20.0, 0.0, 180.0, m->p.sonar_width_deg[9]) \
    PREAL(250, "ins_period", "parameter", "INS sample period", "s", 0.1, 0.0, AUV_NO_MAX, m->p.ins_period) \
    PREAL(251, "ins_pos_std", "parameter", "INS position noise", "m", 0.0, 0.0, AUV_NO_MAX, m->p.ins_pos_std) \
    PREAL(252, "ins_psi_std", "parameter", "INS heading noise", "rad", 0.0, 0.0, AUV_NO_MAX, m->p.ins_psi_std) \
    PREAL(253, "ins_vel_std", "parameter", "INS velocity noise", "m/s", 0.0, 0.0, AUV_NO_MAX, m->p.ins_vel_std) \
    PREAL(254, "ins_r_std", "parameter", "INS yaw-rate noise", "rad/s", 0.0, 0.0, AUV_NO_MAX, m->p.ins_r_std) \
    PREAL(255, "internal_step", "parameter", "fixed internal integration step", "s", 0.02, 0.0, AUV_NO_MAX, m->p.internal_step) \
    PREAL(256, "initial_north", "parameter", "initial position north", "m", 90.0, AUV_NO_MIN, AUV_NO_MAX, m->p.initial_north) \
    PREAL(257, "initial_east", "parameter", "initial position east", "m", 180.0, AUV_NO_MIN, AUV_NO_MAX, m->p.initial_east) \
    PREAL(258, "initial_psi", "parameter", "initial heading", "rad", 1.5707963267948966, AUV_NO_MIN, AUV_NO_MAX, m->p.initial_psi) \
    PREAL(259, "initial_u", "parameter", "initial surge velocity relative to the water", "m/s", 0.0, AUV_NO_MIN, AUV_NO_MAX, m->p.initial_u) \
    PREAL(260, "world_north", "parameter", "world extent along north", "m", 180.0, 0.0, AUV_NO_MAX, m->p.world_north) \
    PREAL(261, "world_east", "parameter", "world extent along east", "m", 360.0, 0.0, AUV_NO_MAX, m->p.world_east) \
    PBOOL(262, "walls", "parameter", "the world boundary is an obstacle the sonars see", 1, m->p.walls) \
    PINT(263, "seed", "parameter", "seed of sensor noise and dropouts", 0, m->p.seed) \
    PREAL(265, "max_communication_step", "parameter", "longest communication step fmi2DoStep accepts, so that one call returns in bounded time", "s", 60.0, 0.0, AUV_NO_MAX, m->p.max_communication_step) \
    PSTR(264, "obstacles", "obstacles as 'box N E SIZE_N SIZE_E [ANGLE_DEG]; circle N E R; polygon N1 E1 ...' (empty: open water)")

#endif
