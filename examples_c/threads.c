/* One rl_map shared by N threads, each with its own rl_localizer, localizing the same query:
 * every result must be bit-identical to the single-threaded one.
 * usage: threads MAP QUERY_IMAGE "MODEL W H params..." "qw qx qy qz tx ty tz" N
 * Models: $RENDERLOC_MODELS. Uses the light object configuration of localize.c. */
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <renderloc.h>

typedef struct {
    const rl_map *map;
    const rl_image *image;
    const rl_camera *camera;
    const rl_pose *prior;
    rl_localizer_config cfg;
    rl_status status;
    rl_result result;
} job;

static void configure(rl_localizer_config *cfg) {
    cfg->height_from_map = 0;
    cfg->seed_radius_m = 0.3;
    cfg->seed_yaw_range_deg = 20;
    cfg->max_center_jump_m = 1.0;
    cfg->num_seeds = 4;
    cfg->max_keypoints = 256;
    cfg->iterations = 1;
    cfg->threads = 1;
}

static void *run(void *arg) {
    job *j = arg;
    rl_localizer *loc = NULL;
    j->status = rl_localizer_new(&j->cfg, &loc);
    if (j->status == RL_OK) {
        memset(&j->result, 0, sizeof j->result);
        j->result.struct_size = sizeof j->result;
        j->status = rl_localize(loc, j->map, j->image, j->camera, j->prior, &j->result);
    }
    rl_localizer_free(loc);
    return NULL;
}

static int same(const rl_result *a, const rl_result *b) {
    return a->outcome == b->outcome && a->inliers == b->inliers && memcmp(&a->pose, &b->pose, sizeof a->pose) == 0;
}

int main(int argc, char **argv) {
    if (argc != 6) { fprintf(stderr, "usage: %s MAP IMAGE CAMERA PRIOR N\n", argv[0]); return 2; }
    int n = atoi(argv[5]);
    if (n < 1 || n > 64) { fprintf(stderr, "N must be in 1..64\n"); return 2; }
    rl_camera cam;
    rl_pose prior;
    if (rl_camera_parse(argv[3], &cam) != RL_OK) { fprintf(stderr, "bad camera\n"); return 2; }
    if (sscanf(argv[4], "%lf %lf %lf %lf %lf %lf %lf", &prior.q[0], &prior.q[1], &prior.q[2], &prior.q[3], &prior.t[0], &prior.t[1], &prior.t[2]) != 7) {
        fprintf(stderr, "bad prior\n"); return 2;
    }
    rl_map *map = NULL;
    rl_owned_image *img = NULL;
    rl_image view;
    if (rl_map_load(argv[1], &map) != RL_OK || rl_image_load(argv[2], &img) != RL_OK || rl_owned_image_view(img, &view) != RL_OK) {
        char msg[512];
        rl_last_error_message(msg, sizeof msg);
        fprintf(stderr, "load: %s\n", msg);
        rl_map_free(map);
        rl_owned_image_free(img);
        return 1;
    }
    job ref = {map, &view, &cam, &prior, {0}, 0, {0}};
    rl_localizer_config_default(&ref.cfg, sizeof ref.cfg, RL_PROFILE_PHONE);
    configure(&ref.cfg);
    run(&ref);
    int failures = 0;
    if (ref.status != RL_OK) { fprintf(stderr, "reference: %s\n", rl_status_name(ref.status)); failures++; }
    job *jobs = calloc((size_t)n, sizeof *jobs);
    pthread_t *tid = calloc((size_t)n, sizeof *tid);
    for (int i = 0; i < n && !failures; i++) {
        jobs[i] = ref;
        if (pthread_create(&tid[i], NULL, run, &jobs[i]) != 0) { fprintf(stderr, "pthread_create\n"); n = i; failures++; }
    }
    for (int i = 0; i < n && tid[i]; i++) pthread_join(tid[i], NULL);
    for (int i = 0; i < n && !ref.status; i++) {
        if (jobs[i].status != RL_OK || !same(&jobs[i].result, &ref.result)) {
            printf("thread %d: status %s, outcome %d, inliers %u: differs from the single-threaded run\n", i, rl_status_name(jobs[i].status),
                   jobs[i].result.outcome, jobs[i].result.inliers);
            failures++;
        }
    }
    printf("%d threads over one map: %s (outcome %d, %u inliers)\n", n, failures ? "FAILED" : "all bit-identical to the single-threaded run",
           ref.result.outcome, ref.result.inliers);
    free(jobs);
    free(tid);
    rl_owned_image_free(img);
    rl_map_free(map);
    return failures != 0;
}
