/* SPDX-License-Identifier: MIT */
/* Several cameras (host): merging their trees or samples, near lights triangulated from them,
 * and `envprobe merge`, the client that reads devices or files, survives dropouts and can
 * serve the merged lights with a device's endpoints. */
#ifndef EP_MERGE_PORT_H
#define EP_MERGE_PORT_H
#include "../../envprobe.h"

/* A near light: a point at pos (metres, the cameras' frame) with intensity rgb, so that a
 * surface at distance r facing it receives rgb / r² (radiance·sr·m², the units of a light's
 * rgb times m²). */
typedef struct {
    double pos[3];
    double rgb[3];
    unsigned cameras;   /* how many cameras' estimates of its intensity agreed (within 1.5x of their median) */
    double residual_m;  /* the rays' RMS distance from pos */
} mg_point;

#define MG_MAX_POINTS 8

typedef struct {
    double contrast;     /* a source's radiance over the map's median radiance, at least (30) */
    double min_share;    /* a source's share of a camera's power, at least (0.01) */
    double group_deg;    /* leaves whose centroids are this close to the brightest join its source (6) */
    double max_range_m;  /* farther than this from the cameras, a source counts as distant (0: 5x their widest spacing) */
} mg_near_cfg;
void mg_near_defaults(mg_near_cfg *c);

/* Finds compact sources in the trees, matches them across cameras by their rays from pos[j],
 * and triangulates those every camera sees (their rays within 3 cm + 0.5% of the range of one
 * point, no farther than max_range_m, and three intensities, or two of two, within 1.5x of
 * their median);
 * each found source's leaves in the matched trees are replaced by the map's median radiance,
 * so the merge sees only the distant light. Returns the points (at most MG_MAX_POINTS). */
unsigned mg_near(ep_q2compact *tree, const double (*pos)[3], unsigned k, const mg_near_cfg *cfg, mg_point *pt);

/* The points as directional lights for a surface at `at`, appended to ls (its cap permitting),
 * in ls's rgb scale. */
void mg_points_as_lights(const mg_point *pt, unsigned np, const double at[3], ep_lightset *ls);

/* Weights for a target `at` from the camera positions: bilinear inside the rectangle of four
 * corner cameras (in the order x0y0, x1y0, x0y1, x1y1), else inverse squared distance. */
void mg_weights_at(const double (*pos)[3], unsigned k, const double at[3], double *w);

/* Algorithm 2 over k compact trees with weights w (0 leaves a camera out): out gets exactly
 * ep_q2_count(n) lights (caller's light and cap, at least ep_q2_count(n) + 2: where dark quads
 * let the tree hold one or two more, the faintest are folded into their nearest neighbours, so
 * the count never changes), merged (if not NULL, its leaf and cap set) the merged tree. 0, or 1
 * after saying why. */
int mg_merge_q2(const ep_q2compact *const *tree, const double *w, unsigned k, uint32_t n, uint8_t placement, ep_lightset *out,
                ep_q2compact *merged, ep_q2merge_info *info);

/* The JSON light set of DESIGN.md with a "points" array: {"pos":[x,y,z],"rgb":[r,g,b],"cameras":C}. */
size_t mg_json(const ep_lightset *ls, const mg_point *pt, unsigned np, char *buf, size_t cap);

int cmd_merge(int argc, char **argv);
/* The four-corner scenario (multicam.c). */
int cmd_multicam(int argc, char **argv);
#endif
