/* The AUV model: dynamics (Eq. 1-9), propeller allocation, sonars, INS, collision and
 * target detection. No FMI here; see fmi2_glue.c and auv_batch.c for the two front ends. */
#include "auv_model.h"
#include "auv_variables.h"

#include <ctype.h>
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

/* glibc 2.29 gave log() a new symbol version (the same algorithm without the SVID error
 * wrapper, which only acts for x <= 0; Box-Muller's argument is in (0, 1)). The package's build
 * (CMakeLists.txt, which links libm) binds the baseline version, so the shipped binary loads on
 * glibc before 2.29; a build from the FMU's sources elsewhere uses its own glibc's. */
#if defined(AUV_GLIBC_BASELINE_LOG) && defined(__GLIBC__) && defined(__x86_64__)
__asm__(".symver log,log@GLIBC_2.2.5");
#endif

static double clampd(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }
/* sqrt of the sum of squares: libm's hypot guards against overflow we cannot have here, and is
 * several times slower on the hot path (collision and sonar checks run 50 times a second). */
static double norm2(double a, double b) { return sqrt(a * a + b * b); }

/* ------------------------------------------------------------------ random numbers ---- */
/* xoshiro256** seeded through splitmix64: small, fast, and the same on every platform, so a
 * seed gives the same sensor noise in the FMU and in the batch path. */
static uint64_t splitmix64(uint64_t *x) {
    uint64_t z = (*x += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}
static uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }
static uint64_t rng_next(uint64_t s[4]) {
    uint64_t result = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
    s[2] ^= s[0]; s[3] ^= s[1]; s[1] ^= s[2]; s[0] ^= s[3]; s[2] ^= t; s[3] = rotl(s[3], 45);
    return result;
}
static double rng_uniform(auv_state *s) { /* in (0, 1) */
    return ((double)(rng_next(s->rng) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}
static double rng_normal(auv_state *s) { /* Box-Muller, keeping the spare */
    if (s->has_spare_normal) { s->has_spare_normal = 0; return s->spare_normal; }
    double u1 = rng_uniform(s), u2 = rng_uniform(s);
    double rad = sqrt(-2.0 * log(u1)), ang = 2.0 * M_PI * u2;
    s->spare_normal = rad * sin(ang);
    s->has_spare_normal = 1;
    return rad * cos(ang);
}

/* ---------------------------------------------------------------------- defaults ---- */
/* Every number here is documented in docs/plant.md with its source or calibration. The
 * variable table (auv_variables.h) carries the same defaults as FMU start values. */
void auv_set_defaults(auv_model *m) {
    memset(m, 0, sizeof *m);
    /* start values come from the one variable table */
#define AUV_START_REAL(vr, name, caus, desc, unit, start, min, max, lvalue) lvalue = (start);
#define AUV_START_INT(vr, name, caus, desc, start, lvalue) lvalue = (start);
#define AUV_START_BOOL(vr, name, caus, desc, start, lvalue) lvalue = (start);
    AUV_VARIABLES(AUV_START_REAL, AUV_START_INT, AUV_START_BOOL, AUV_IGNORE_STRING, AUV_IGNORE_OUTPUT_REAL, AUV_IGNORE_OUTPUT_BOOL)
#undef AUV_START_REAL
#undef AUV_START_INT
#undef AUV_START_BOOL
    m->world_dirty = 1;
}

void auv_free(auv_model *m) {
    free(m->obstacles);
    m->obstacles = NULL;
    auv_world_free(&m->world);
}

int auv_set_obstacles(auv_model *m, const char *text) {
    char *copy = strdup(text ? text : "");
    if (!copy) { snprintf(m->error, AUV_ERROR_LEN, "out of memory"); return -1; }
    free(m->obstacles);
    m->obstacles = copy;
    m->world_dirty = 1;
    return 0;
}

/* ------------------------------------------------------------------------- world ---- */
/* Obstacle string: entries separated by ';', numbers by spaces or commas, in metres and
 * degrees, points as north east:
 *   box N E SIZE_N SIZE_E [ANGLE_DEG]     (angle clockwise from north, about the centre)
 *   circle N E RADIUS
 *   polygon N1 E1 N2 E2 N3 E3 ...         (simple polygon, at least 3 points)
 * Boxes become 4-point polygons. */
void auv_world_free(auv_world *w) {
    free(w->obstacles); free(w->vn); free(w->ve); free(w->scratch);
    memset(w, 0, sizeof *w);
}

static int push_vertex(auv_world *w, int *cap, double n, double e) {
    if (w->n_vertices == *cap) {
        int nc = *cap ? 2 * *cap : 64;
        double *a = realloc(w->vn, nc * sizeof(double)), *b;
        if (!a) return -1;
        w->vn = a;
        b = realloc(w->ve, nc * sizeof(double));
        if (!b) return -1;
        w->ve = b;
        *cap = nc;
    }
    w->vn[w->n_vertices] = n; w->ve[w->n_vertices] = e; w->n_vertices++;
    return 0;
}

static void finish_polygon(auv_world *w, auv_obstacle *o) {
    double cn = 0, ce = 0, rmax = 0;
    for (int k = 0; k < o->n_vertices; k++) { cn += w->vn[o->first_vertex + k]; ce += w->ve[o->first_vertex + k]; }
    cn /= o->n_vertices; ce /= o->n_vertices;
    for (int k = 0; k < o->n_vertices; k++) {
        double d = norm2(w->vn[o->first_vertex + k] - cn, w->ve[o->first_vertex + k] - ce);
        if (d > rmax) rmax = d;
    }
    o->cn = cn; o->ce = ce; o->radius = rmax;
}

int auv_world_parse(auv_world *w, const char *text, char *err, int err_len) {
    auv_world_free(w);
    int cap_obs = 0, cap_v = 0, entry = 0;
    const char *p = text ? text : "";
    while (*p) {
        while (*p && (isspace((unsigned char)*p) || *p == ';')) p++;
        if (!*p) break;
        entry++;
        char kind[16] = {0};
        int k = 0;
        while (*p && isalpha((unsigned char)*p) && k < 15) kind[k++] = (char)tolower((unsigned char)*p++);
        double num[2 * 256];
        int nn = 0;
        for (;;) {
            while (*p && (isspace((unsigned char)*p) || *p == ',')) p++;
            if (!*p || *p == ';') break;
            char *end;
            double x = strtod(p, &end);
            if (end == p) {
                snprintf(err, err_len, "obstacles: entry %d (%s): '%.20s' is not a number", entry, kind, p);
                auv_world_free(w); return -1;
            }
            if (!isfinite(x)) {
                snprintf(err, err_len, "obstacles: entry %d (%s): value %d is not finite", entry, kind, nn + 1);
                auv_world_free(w); return -1;
            }
            if (nn == (int)(sizeof num / sizeof num[0])) {
                snprintf(err, err_len, "obstacles: entry %d (%s): more than %d numbers", entry, kind, nn);
                auv_world_free(w); return -1;
            }
            num[nn++] = x;
            p = end;
        }
        if (w->n_obstacles == cap_obs) {
            int nc = cap_obs ? 2 * cap_obs : 16;
            auv_obstacle *a = realloc(w->obstacles, nc * sizeof *a);
            if (!a) { snprintf(err, err_len, "out of memory"); auv_world_free(w); return -1; }
            w->obstacles = a; cap_obs = nc;
        }
        auv_obstacle *o = &w->obstacles[w->n_obstacles];
        memset(o, 0, sizeof *o);
        if (strcmp(kind, "circle") == 0) {
            if (nn != 3 || num[2] <= 0) {
                snprintf(err, err_len, "obstacles: entry %d (circle) needs 'N E RADIUS' with RADIUS > 0, got %d numbers", entry, nn);
                auv_world_free(w); return -1;
            }
            o->kind = AUV_OBS_CIRCLE; o->cn = num[0]; o->ce = num[1]; o->radius = num[2];
        } else if (strcmp(kind, "box") == 0) {
            if ((nn != 4 && nn != 5) || num[2] <= 0 || num[3] <= 0) {
                snprintf(err, err_len, "obstacles: entry %d (box) needs 'N E SIZE_N SIZE_E [ANGLE_DEG]' with sizes > 0", entry);
                auv_world_free(w); return -1;
            }
            double a = (nn == 5 ? num[4] : 0.0) * M_PI / 180.0, c = cos(a), s = sin(a);
            double hn = num[2] / 2, he = num[3] / 2;
            const double corner[4][2] = {{-hn, -he}, {-hn, he}, {hn, he}, {hn, -he}};
            o->kind = AUV_OBS_POLYGON; o->first_vertex = w->n_vertices; o->n_vertices = 4;
            for (int q = 0; q < 4; q++) {
                /* rotation clockwise from north, the same sense as psi in Eq. (3) */
                double dn = c * corner[q][0] - s * corner[q][1], de = s * corner[q][0] + c * corner[q][1];
                if (push_vertex(w, &cap_v, num[0] + dn, num[1] + de)) { snprintf(err, err_len, "out of memory"); auv_world_free(w); return -1; }
            }
            finish_polygon(w, o);
        } else if (strcmp(kind, "polygon") == 0) {
            if (nn < 6 || nn % 2) {
                snprintf(err, err_len, "obstacles: entry %d (polygon) needs at least 3 points as 'N1 E1 N2 E2 N3 E3 ...', got %d numbers", entry, nn);
                auv_world_free(w); return -1;
            }
            o->kind = AUV_OBS_POLYGON; o->first_vertex = w->n_vertices; o->n_vertices = nn / 2;
            for (int q = 0; q < nn; q += 2)
                if (push_vertex(w, &cap_v, num[q], num[q + 1])) { snprintf(err, err_len, "out of memory"); auv_world_free(w); return -1; }
            finish_polygon(w, o);
        } else {
            snprintf(err, err_len, "obstacles: entry %d: unknown kind '%s' (expected box, circle or polygon)", entry, kind);
            auv_world_free(w); return -1;
        }
        w->n_obstacles++;
    }
    w->scratch = malloc((size_t)(w->n_obstacles > 0 ? w->n_obstacles : 1) * sizeof(double));
    if (!w->scratch) { snprintf(err, err_len, "out of memory"); auv_world_free(w); return -1; }
    return 0;
}

/* -------------------------------------------------------------------- geometry ---- */
static double cross2(double an, double ae, double bn, double be) { return an * be - ae * bn; }

/* Squared distance from point p to segment a-b. */
static double point_seg_dist2(double pn, double pe, double an, double ae, double bn, double be) {
    double sn = bn - an, se = be - ae, len2 = sn * sn + se * se;
    double t = len2 > 0 ? clampd(((pn - an) * sn + (pe - ae) * se) / len2, 0.0, 1.0) : 0.0;
    double dn = pn - (an + t * sn), de = pe - (ae + t * se);
    return dn * dn + de * de;
}

/* Squared distance between segments p0-p1 and q0-q1 (0 when they cross). */
static double seg_seg_dist2(double p0n, double p0e, double p1n, double p1e,
                            double q0n, double q0e, double q1n, double q1e) {
    double dn = p1n - p0n, de = p1e - p0e, en = q1n - q0n, ee = q1e - q0e;
    double d1 = cross2(en, ee, p0n - q0n, p0e - q0e), d2 = cross2(en, ee, p1n - q0n, p1e - q0e);
    double d3 = cross2(dn, de, q0n - p0n, q0e - p0e), d4 = cross2(dn, de, q1n - p0n, q1e - p0e);
    if (((d1 > 0 && d2 < 0) || (d1 < 0 && d2 > 0)) && ((d3 > 0 && d4 < 0) || (d3 < 0 && d4 > 0))) return 0.0;
    /* otherwise the minimum is at an endpoint of one against the other */
    return fmin(fmin(point_seg_dist2(p0n, p0e, q0n, q0e, q1n, q1e), point_seg_dist2(p1n, p1e, q0n, q0e, q1n, q1e)),
                fmin(point_seg_dist2(q0n, q0e, p0n, p0e, p1n, p1e), point_seg_dist2(q1n, q1e, p0n, p0e, p1n, p1e)));
}

static double point_seg_dist(double pn, double pe, double an, double ae, double bn, double be) {
    return sqrt(point_seg_dist2(pn, pe, an, ae, bn, be));
}

/* Even-odd point-in-polygon test (the polygon may be concave). */
static int point_in_polygon(const auv_world *w, const auv_obstacle *o, double pn, double pe) {
    int inside = 0;
    for (int i = 0, j = o->n_vertices - 1; i < o->n_vertices; j = i++) {
        double in = w->vn[o->first_vertex + i], ie = w->ve[o->first_vertex + i];
        double jn = w->vn[o->first_vertex + j], je = w->ve[o->first_vertex + j];
        if ((ie > pe) != (je > pe) && pn < (jn - in) * (pe - ie) / (je - ie) + in) inside = !inside;
    }
    return inside;
}

static double segment_obstacle_dist(const auv_world *w, const auv_obstacle *o,
                                    double an, double ae, double bn, double be) {
    if (o->kind == AUV_OBS_CIRCLE) {
        double d = point_seg_dist(o->cn, o->ce, an, ae, bn, be) - o->radius;
        return d > 0 ? d : 0.0;
    }
    if (point_in_polygon(w, o, an, ae) || point_in_polygon(w, o, bn, be)) return 0.0;
    double best = DBL_MAX;
    for (int i = 0, j = o->n_vertices - 1; i < o->n_vertices; j = i++) {
        double d2 = seg_seg_dist2(an, ae, bn, be, w->vn[o->first_vertex + j], w->ve[o->first_vertex + j],
                                  w->vn[o->first_vertex + i], w->ve[o->first_vertex + i]);
        if (d2 < best) best = d2;
        if (best == 0.0) break;
    }
    return sqrt(best);
}

/* Distance from segment a-b to the nearest obstacle or wall, exact when it is below `limit`;
 * otherwise some value >= limit (the search stops once nothing nearer than `limit` remains). */
static double clearance_below(const auv_model *m, double an, double ae, double bn, double be, double limit) {
    double best = limit;
    if (m->p.walls) {
        /* distance to each boundary line is linear along the segment: the minimum is at an end */
        const double ends[2][2] = {{an, ae}, {bn, be}};
        for (int k = 0; k < 2; k++) {
            double d = fmin(fmin(ends[k][0], m->p.world_north - ends[k][0]), fmin(ends[k][1], m->p.world_east - ends[k][1]));
            if (d < best) best = d;
        }
        if (best < 0) best = 0;
    }
    double mn = 0.5 * (an + bn), me = 0.5 * (ae + be), half = 0.5 * norm2(bn - an, be - ae);
    /* broad phase: lower bounds from the bounding circles; exact distances in increasing order
     * of the bound, stopping as soon as no remaining obstacle can be nearer */
    const auv_world *w = &m->world;
    double *lower = w->scratch;
    for (int i = 0; i < w->n_obstacles; i++) {
        const auv_obstacle *o = &w->obstacles[i];
        lower[i] = norm2(o->cn - mn, o->ce - me) - o->radius - half;
    }
    while (best > 0) {
        int k = -1;
        double lo = best;
        for (int i = 0; i < w->n_obstacles; i++) if (lower[i] < lo) { lo = lower[i]; k = i; }
        if (k < 0) break;
        lower[k] = DBL_MAX; /* done */
        double d = segment_obstacle_dist(w, &w->obstacles[k], an, ae, bn, be);
        if (d < best) best = d;
    }
    return best;
}

double auv_segment_clearance(const auv_model *m, double an, double ae, double bn, double be) {
    return clearance_below(m, an, ae, bn, be, DBL_MAX);
}

/* ----------------------------------------------------------------------- sonars ---- */
/* A sonar is a cone (wedge) from its mount point, bearing b relative to the heading
 * (clockwise positive) and full width w. Its reading is the distance to the nearest point of
 * any obstacle or wall inside the cone, capped at the range: exact, not sampled rays, so a
 * thin obstacle between two sonars' centrelines is still seen by a cone that covers it. */
typedef struct { double on, oe; double d1n, d1e, d2n, d2e; double cn, ce; int is_ray; } wedge;

/* Portion of segment a-b (t in [t0, t1]) inside the wedge; returns 0 when empty. */
static int clip_segment_to_wedge(const wedge *g, double an, double ae, double dn, double de, double *t0, double *t1) {
    double lo = 0.0, hi = 1.0;
    /* constraint: cross(d1, p) >= 0 and cross(p, d2) >= 0, with p = a + t d relative to O */
    double c0 = cross2(g->d1n, g->d1e, an, ae), c1 = cross2(g->d1n, g->d1e, dn, de);
    double e0 = cross2(an, ae, g->d2n, g->d2e), e1 = cross2(dn, de, g->d2n, g->d2e);
    const double cs[2][2] = {{c0, c1}, {e0, e1}};
    for (int k = 0; k < 2; k++) {
        double k0 = cs[k][0], k1 = cs[k][1];
        if (fabs(k1) < 1e-15) { if (k0 < 0) return 0; continue; }
        double t = -k0 / k1;
        if (k1 > 0) { if (t > lo) lo = t; } else { if (t < hi) hi = t; }
    }
    if (lo > hi) return 0;
    *t0 = lo; *t1 = hi;
    return 1;
}

static double wedge_segment_dist(const wedge *g, double an, double ae, double bn, double be) {
    an -= g->on; ae -= g->oe; bn -= g->on; be -= g->oe;
    double dn = bn - an, de = be - ae;
    if (g->is_ray) { /* ray along cn, ce against the segment */
        double den = cross2(g->cn, g->ce, dn, de);
        if (fabs(den) < 1e-15) return DBL_MAX;
        double s = cross2(an, ae, dn, de) / den;   /* distance along the ray */
        double t = cross2(an, ae, g->cn, g->ce) / den; /* position on the segment */
        return (s >= 0 && t >= 0 && t <= 1) ? s : DBL_MAX;
    }
    double t0, t1;
    if (!clip_segment_to_wedge(g, an, ae, dn, de, &t0, &t1)) return DBL_MAX;
    double len2 = dn * dn + de * de;
    double t = len2 > 0 ? clampd(-(an * dn + ae * de) / len2, t0, t1) : t0;
    return norm2(an + t * dn, ae + t * de);
}

static double ray_circle(double on, double oe, double un, double ue, double cn, double ce, double r) {
    double pn = cn - on, pe = ce - oe, b = pn * un + pe * ue, c = pn * pn + pe * pe - r * r;
    double disc = b * b - c;
    if (disc < 0) return DBL_MAX;
    double s = b - sqrt(disc);
    if (s < 0) s = b + sqrt(disc) >= 0 ? 0.0 : DBL_MAX; /* origin inside: 0 */
    return s;
}

static double wedge_circle_dist(const wedge *g, double cn, double ce, double r) {
    double pn = cn - g->on, pe = ce - g->oe, dc = norm2(pn, pe);
    if (dc <= r) return 0.0;
    if (g->is_ray) return ray_circle(g->on, g->oe, g->cn, g->ce, cn, ce, r);
    /* nearest point of the disc is along the centre direction: inside the wedge? */
    if (cross2(g->d1n, g->d1e, pn, pe) >= 0 && cross2(pn, pe, g->d2n, g->d2e) >= 0) return dc - r;
    /* otherwise the nearest point of disc-in-wedge lies on a boundary ray (convexity) */
    return fmin(ray_circle(g->on, g->oe, g->d1n, g->d1e, cn, ce, r), ray_circle(g->on, g->oe, g->d2n, g->d2e, cn, ce, r));
}

static void make_wedge(const auv_model *m, int i, double north, double east, double psi, wedge *g) {
    double c = cos(psi), s = sin(psi);
    g->on = north + c * m->p.sonar_x; /* Eq. (3): body x along the heading */
    g->oe = east + s * m->p.sonar_x;
    double b = psi + m->p.sonar_bearing_deg[i] * M_PI / 180.0, hw = 0.5 * m->p.sonar_width_deg[i] * M_PI / 180.0;
    g->cn = cos(b); g->ce = sin(b);
    g->d1n = cos(b - hw); g->d1e = sin(b - hw);
    g->d2n = cos(b + hw); g->d2e = sin(b + hw);
    g->is_ray = hw < 1e-9;
}

double auv_sonar_range(const auv_model *m, int i, double north, double east, double psi) {
    wedge g;
    make_wedge(m, i, north, east, psi, &g);
    double best = m->p.sonar_range_max;
    if (m->p.walls) {
        double N = m->p.world_north, E = m->p.world_east;
        const double w[4][4] = {{0, 0, 0, E}, {0, E, N, E}, {N, E, N, 0}, {N, 0, 0, 0}};
        for (int k = 0; k < 4; k++) best = fmin(best, wedge_segment_dist(&g, w[k][0], w[k][1], w[k][2], w[k][3]));
    }
    const auv_world *wd = &m->world;
    for (int k = 0; k < wd->n_obstacles; k++) {
        const auv_obstacle *o = &wd->obstacles[k];
        if (norm2(o->cn - g.on, o->ce - g.oe) - o->radius >= best) continue; /* out of reach */
        if (o->kind == AUV_OBS_CIRCLE) { best = fmin(best, wedge_circle_dist(&g, o->cn, o->ce, o->radius)); continue; }
        if (point_in_polygon(wd, o, g.on, g.oe)) return 0.0;
        for (int a = 0, b = o->n_vertices - 1; a < o->n_vertices; b = a++)
            best = fmin(best, wedge_segment_dist(&g, wd->vn[o->first_vertex + b], wd->ve[o->first_vertex + b],
                                                 wd->vn[o->first_vertex + a], wd->ve[o->first_vertex + a]));
    }
    return best < m->p.sonar_range_max ? best : m->p.sonar_range_max;
}

/* --------------------------------------------------------------------- dynamics ---- */
/* Propeller allocation: the normalised surge force and yaw moment of the paper map to the two
 * stern propellers, T_port = F (s + y), T_starboard = F (s - y), each saturating at +-F.
 * So s = 1 is the full forward force 2F and y = 1 the full yaw moment 2 F d. */
static void allocate(const auv_model *m, double surge, double yaw, double *tp, double *ts) {
    double F = m->p.thrust_max;
    *tp = clampd(F * (surge + yaw), -F, F);
    *ts = clampd(F * (surge - yaw), -F, F);
}

/* nu_r_dot = M^-1 (tau - C(nu_r) nu_r - D(nu_r) nu_r), Eq. (2) with g(eta) = 0. */
static void nu_dot(const auv_params *p, const double Minv[3][3], const double nu[3], double tau_u, double tau_r, double out[3]) {
    double u = nu[0], v = nu[1], r = nu[2], au = fabs(u), av = fabs(v), ar = fabs(r), m = p->mass;
    /* C(nu) nu, Eq. (6)-(7) */
    double Cn0 = -m * v * r + (p->Y_vdot * v + p->Y_rdot * r) * r;
    double Cn1 = m * u * r - p->X_udot * u * r;
    double Cn2 = (m * v * u - m * u * v) + (-p->Y_vdot * v - p->Y_rdot * r) * u + p->X_udot * u * v;
    /* D(nu) nu, Eq. (8)-(9) (the coefficients are negative, D is positive definite) */
    double Dn0 = -(p->X_u + p->X_uu * au) * u;
    double Dn1 = -(p->Y_v + p->Y_vv * av + p->Y_rv * ar) * v - (p->Y_r + p->Y_vr * av + p->Y_rr * ar) * r;
    double Dn2 = -(p->N_v + p->N_vv * av + p->N_rv * ar) * v - (p->N_r + p->N_vr * av + p->N_rr * ar) * r;
    double f0 = tau_u - Cn0 - Dn0, f1 = -Cn1 - Dn1, f2 = tau_r - Cn2 - Dn2;
    for (int i = 0; i < 3; i++) out[i] = Minv[i][0] * f0 + Minv[i][1] * f1 + Minv[i][2] * f2;
}

static void mass_inverse(const auv_params *p, double Minv[3][3]) {
    /* M = M_RB + M_A, Eq. (4)-(5) */
    double a = p->mass - p->X_udot, b = p->mass - p->Y_vdot, c = -p->Y_rdot, d = p->Iz - p->N_rdot;
    double det = b * d - c * c;
    memset(Minv, 0, 9 * sizeof(double));
    Minv[0][0] = 1.0 / a;
    Minv[1][1] = d / det; Minv[1][2] = -c / det;
    Minv[2][1] = -c / det; Minv[2][2] = b / det;
}

/* state x = [north, east, psi, u_r, v_r, r]; Eq. (1) with nu = nu_r + nu_c (Eq. 15) */
static void deriv(const auv_params *p, const double Minv[3][3], const double x[6], double tau_u, double tau_r,
                  double cur_n, double cur_e, double dx[6]) {
    double c = cos(x[2]), s = sin(x[2]);
    dx[0] = c * x[3] - s * x[4] + cur_n;
    dx[1] = s * x[3] + c * x[4] + cur_e;
    dx[2] = x[5];
    nu_dot(p, Minv, x + 3, tau_u, tau_r, dx + 3);
}

static void hull_segment(const auv_model *m, double *an, double *ae, double *bn, double *be) {
    double half = 0.5 * m->p.length - m->p.hull_radius, c = cos(m->s.eta[2]), s = sin(m->s.eta[2]);
    *an = m->s.eta[0] - c * half; *ae = m->s.eta[1] - s * half;
    *bn = m->s.eta[0] + c * half; *be = m->s.eta[1] + s * half;
}

static void sample_sonars(auv_model *m) {
    for (int i = 0; i < AUV_N_SONARS; i++) {
        double r = auv_sonar_range(m, i, m->s.eta[0], m->s.eta[1], m->s.eta[2]);
        if (m->p.sonar_dropout > 0 && rng_uniform(&m->s) < m->p.sonar_dropout) r = m->p.sonar_range_max;
        else if (m->p.sonar_noise_std > 0 && r < m->p.sonar_range_max)
            r = clampd(r + m->p.sonar_noise_std * rng_normal(&m->s), 0.0, m->p.sonar_range_max);
        m->s.sonar[i] = r;
    }
}

static void ground_velocity(const auv_model *m, double out[3]) {
    double c = cos(m->s.eta[2]), s = sin(m->s.eta[2]);
    /* nu = nu_r + R(psi)^T v_c */
    out[0] = m->s.nu_r[0] + c * m->in.current_north + s * m->in.current_east;
    out[1] = m->s.nu_r[1] - s * m->in.current_north + c * m->in.current_east;
    out[2] = m->s.nu_r[2];
}

static void sample_ins(auv_model *m) {
    double nu[3];
    ground_velocity(m, nu);
    const double truth[6] = {m->s.eta[0], m->s.eta[1], m->s.eta[2], nu[0], nu[1], nu[2]};
    const double sd[6] = {m->p.ins_pos_std, m->p.ins_pos_std, m->p.ins_psi_std, m->p.ins_vel_std, m->p.ins_vel_std, m->p.ins_r_std};
    for (int i = 0; i < 6; i++) m->s.ins[i] = truth[i] + (sd[i] > 0 ? sd[i] * rng_normal(&m->s) : 0.0);
}

/* Collision (shell) and arrival (hull) at the current pose; both latch. The distance is needed
 * exactly only where it can trigger a collision or lower min_clearance, so the search is cut
 * there; `exact` asks for the exact clearance too (for the output, once per communication step). */
static void check_contacts(auv_model *m, int exact) {
    double an, ae, bn, be;
    hull_segment(m, &an, &ae, &bn, &be);
    auv_state *s = &m->s;
    /* The segment's distance to the world is 1-Lipschitz in the motion of its points, so a lower
     * bound carried from the last search, less the motion since, often shows that nothing can
     * have changed (no collision, no new minimum) without searching at all. */
    double limit = exact ? DBL_MAX : fmax(m->p.shell_radius, s->min_clearance + m->p.hull_radius);
    if (exact || s->clearance_bound - s->moved_since_bound < limit) {
        double d = clearance_below(m, an, ae, bn, be, limit); /* exact below limit, else >= limit */
        if (exact) s->clearance = d - m->p.hull_radius;
        if (d - m->p.hull_radius < s->min_clearance) s->min_clearance = d - m->p.hull_radius;
        if (d <= m->p.shell_radius) s->collided = 1;
        s->clearance_bound = d;
        s->moved_since_bound = 0.0;
    }
    const auv_inputs *in = &m->in;
    if (in->target_north != m->s.last_target[0] || in->target_east != m->s.last_target[1] || in->target_radius != m->s.last_target[2]) {
        m->s.target_reached = 0; /* a new target clears the latch */
        m->s.last_target[0] = in->target_north; m->s.last_target[1] = in->target_east; m->s.last_target[2] = in->target_radius;
    }
    if (in->target_radius > 0 &&
        point_seg_dist(in->target_north, in->target_east, an, ae, bn, be) <= in->target_radius + m->p.hull_radius)
        m->s.target_reached = 1;
}

static int whole_steps(double period, double h, int *n) {
    double k = period / h;
    *n = (int)llround(k);
    return *n >= 1 && fabs(k - *n) < 1e-9 * fmax(1.0, k);
}

int auv_init(auv_model *m) {
    const auv_params *p = &m->p;
    if (!(p->internal_step > 0)) { snprintf(m->error, AUV_ERROR_LEN, "internal_step must be > 0, got %g", p->internal_step); return -1; }
    if (!whole_steps(p->sonar_period, p->internal_step, &m->substeps_per_sonar)) {
        snprintf(m->error, AUV_ERROR_LEN, "sonar_period %g s is not a whole number of internal steps of %g s", p->sonar_period, p->internal_step); return -1;
    }
    if (!whole_steps(p->ins_period, p->internal_step, &m->substeps_per_ins)) {
        snprintf(m->error, AUV_ERROR_LEN, "ins_period %g s is not a whole number of internal steps of %g s", p->ins_period, p->internal_step); return -1;
    }
    if (!(p->mass > 0 && p->Iz > 0 && p->length > 2 * p->hull_radius && p->hull_radius > 0 && p->shell_radius >= p->hull_radius)) {
        snprintf(m->error, AUV_ERROR_LEN, "mass, Iz, hull_radius must be > 0, length > 2 hull_radius and shell_radius >= hull_radius"); return -1;
    }
    if (!(p->sonar_range_max > 0) || p->sonar_dropout < 0 || p->sonar_dropout > 1) {
        snprintf(m->error, AUV_ERROR_LEN, "sonar_range_max must be > 0 and sonar_dropout in [0, 1]"); return -1;
    }
    for (int i = 0; i < AUV_N_SONARS; i++)
        if (p->sonar_width_deg[i] < 0 || p->sonar_width_deg[i] >= 180) {
            snprintf(m->error, AUV_ERROR_LEN, "sonar_width_deg[%d] must be in [0, 180), got %g", i + 1, p->sonar_width_deg[i]); return -1;
        }
    if (p->walls && !(p->world_north > 0 && p->world_east > 0)) {
        snprintf(m->error, AUV_ERROR_LEN, "world_north and world_east must be > 0 when walls are on"); return -1;
    }
    if (m->world_dirty) {
        if (auv_world_parse(&m->world, m->obstacles, m->error, AUV_ERROR_LEN)) return -1;
        m->world_dirty = 0;
    }
    auv_state *s = &m->s;
    memset(s, 0, sizeof *s);
    uint64_t seed = (uint64_t)(uint32_t)p->seed;
    for (int i = 0; i < 4; i++) s->rng[i] = splitmix64(&seed);
    s->eta[0] = p->initial_north; s->eta[1] = p->initial_east; s->eta[2] = p->initial_psi;
    s->nu_r[0] = p->initial_u; /* relative to the water */
    s->min_clearance = DBL_MAX;
    s->last_target[0] = m->in.target_north; s->last_target[1] = m->in.target_east; s->last_target[2] = m->in.target_radius;
    check_contacts(m, 1);
    sample_sonars(m);
    sample_ins(m);
    allocate(m, m->in.surge_cmd, m->in.yaw_cmd, &s->thrust_port, &s->thrust_starboard);
    auv_update_outputs(m);
    return 0;
}

void auv_step(auv_model *m, int64_t n) {
    auv_state *s = &m->s;
    const auv_params *p = &m->p;
    double Minv[3][3], h = p->internal_step;
    mass_inverse(p, Minv);
    allocate(m, m->in.surge_cmd, m->in.yaw_cmd, &s->thrust_port, &s->thrust_starboard);
    double tau_u = s->thrust_port + s->thrust_starboard;          /* surge force */
    double tau_r = p->prop_offset * (s->thrust_port - s->thrust_starboard); /* yaw moment */
    double cn = m->in.current_north, ce = m->in.current_east;
    for (int64_t k = 0; k < n; k++) {
        /* classical RK4 over one internal step, tau and current held */
        double x[6] = {s->eta[0], s->eta[1], s->eta[2], s->nu_r[0], s->nu_r[1], s->nu_r[2]};
        double k1[6], k2[6], k3[6], k4[6], xt[6];
        deriv(p, Minv, x, tau_u, tau_r, cn, ce, k1);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * h * k1[i];
        deriv(p, Minv, xt, tau_u, tau_r, cn, ce, k2);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + 0.5 * h * k2[i];
        deriv(p, Minv, xt, tau_u, tau_r, cn, ce, k3);
        for (int i = 0; i < 6; i++) xt[i] = x[i] + h * k3[i];
        deriv(p, Minv, xt, tau_u, tau_r, cn, ce, k4);
        for (int i = 0; i < 6; i++) x[i] += h / 6.0 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        /* largest displacement of any point of the hull segment over this step */
        s->moved_since_bound += norm2(x[0] - s->eta[0], x[1] - s->eta[1]) +
                                (0.5 * p->length - p->hull_radius) * fabs(x[2] - s->eta[2]);
        s->eta[0] = x[0]; s->eta[1] = x[1]; s->eta[2] = x[2];
        s->nu_r[0] = x[3]; s->nu_r[1] = x[4]; s->nu_r[2] = x[5];
        s->steps++;
        check_contacts(m, k == n - 1); /* every internal step (0.02 s by default), as the paper */
        if (s->steps % m->substeps_per_sonar == 0) sample_sonars(m);
        if (s->steps % m->substeps_per_ins == 0) sample_ins(m);
    }
    auv_update_outputs(m);
}

/* An angle in (-pi, pi]; one already there is returned unchanged (fmod is exact), so the
 * headings of a vehicle that has not turned past south read as before. */
static double wrap_pi(double a) {
    if (a > -M_PI && a <= M_PI) return a;
    double w = fmod(a, 2.0 * M_PI);
    if (w > M_PI) w -= 2.0 * M_PI;
    else if (w <= -M_PI) w += 2.0 * M_PI;
    return w;
}

/* The state keeps the integrated heading (unwrapped: the dynamics and the motion bound in
 * auv_step see no jump); the outputs wrap it. */
void auv_update_outputs(auv_model *m) {
    auv_outputs *o = &m->out;
    const auv_state *s = &m->s;
    double nu[3];
    ground_velocity(m, nu);
    o->north = s->eta[0]; o->east = s->eta[1]; o->psi = wrap_pi(s->eta[2]);
    o->u = nu[0]; o->v = nu[1]; o->r = nu[2];
    o->ins_north = s->ins[0]; o->ins_east = s->ins[1]; o->ins_psi = wrap_pi(s->ins[2]);
    o->ins_u = s->ins[3]; o->ins_v = s->ins[4]; o->ins_r = s->ins[5];
    for (int i = 0; i < AUV_N_SONARS; i++) o->sonar_range[i] = s->sonar[i];
    o->collided = s->collided; o->target_reached = s->target_reached;
    o->thrust_port = s->thrust_port; o->thrust_starboard = s->thrust_starboard;
    o->clearance = s->clearance; o->min_clearance = s->min_clearance;
    o->time = (double)s->steps * m->p.internal_step;
}

int auv_check_input(auv_model *m, const char *name, double value) {
    if (!isfinite(value)) {
        snprintf(m->error, AUV_ERROR_LEN, "input %s is not a finite number (%g)", name, value); return -1;
    }
    if (strcmp(name, "target_radius") == 0 && value < 0) {
        snprintf(m->error, AUV_ERROR_LEN, "input target_radius must be >= 0 (0: no active target), got %g", value); return -1;
    }
    return 0;
}
