/* Exercises the C ABI the way PX4 or C++ companion code would: load the
 * golden blob, encode an observation, step the actor, and check every
 * error path. Exit status 0 on success. Built and run by scripts/test.sh:
 *   capi_test GOLDEN_DIR                                                  */
#include "swarmpilot.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures;
#define CHECK(c)                                                      \
    do {                                                              \
        if (!(c)) {                                                   \
            fprintf(stderr, "%s:%d: check failed: %s\n", __FILE__, __LINE__, #c); \
            failures++;                                               \
        }                                                             \
    } while (0)

static unsigned char *read_file(const char *path, size_t *len)
{
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *b = malloc((size_t)n);
    if (b && fread(b, 1, (size_t)n, f) != (size_t)n) { free(b); b = NULL; }
    fclose(f);
    *len = (size_t)n;
    return b;
}

static uint32_t bits(float f) { uint32_t u; memcpy(&u, &f, 4); return u; }

int main(int argc, char **argv)
{
    if (argc != 2) { fprintf(stderr, "usage: %s GOLDEN_DIR\n", argv[0]); return 2; }
    char path[4096];
    size_t blob_len = 0, in_len = 0, exp_len = 0;
    snprintf(path, sizeof path, "%s/policy.blob", argv[1]);
    unsigned char *blob = read_file(path, &blob_len);
    snprintf(path, sizeof path, "%s/inputs.bin", argv[1]);
    unsigned char *inputs = read_file(path, &in_len);
    snprintf(path, sizeof path, "%s/expected.txt", argv[1]);
    char *expected = (char *)read_file(path, &exp_len);
    if (!blob || !inputs || !expected) { fprintf(stderr, "cannot read golden files\n"); return 2; }

    static SwpPolicy policy; /* static storage, as on a flight controller */
    static SwpScratch scratch;
    float action[SWP_ACTION_DIM];
    float obs[SWP_OBS_DIM];

    /* Not loaded yet. */
    memset(obs, 0, sizeof obs);
    CHECK(swp_act(&policy, obs, 0, &scratch, action) == SWP_STATUS_NOT_LOADED);

    /* Bad blobs: each error its own status, the storage stays unusable. */
    CHECK(swp_policy_load((const uint8_t *)"NOPE", 4, &policy) == SWP_STATUS_BAD_MAGIC);
    CHECK(swp_policy_load(blob, blob_len - 1, &policy) == SWP_STATUS_TRUNCATED);
    unsigned char *flipped = malloc(blob_len);
    memcpy(flipped, blob, blob_len);
    flipped[blob_len - 1] ^= 1;
    CHECK(swp_policy_load(flipped, blob_len, &policy) == SWP_STATUS_CHECKSUM);
    CHECK(swp_act(&policy, obs, 0, &scratch, action) == SWP_STATUS_NOT_LOADED);
    CHECK(swp_policy_load(NULL, 10, &policy) == SWP_STATUS_INVALID_ARGUMENT);
    CHECK(swp_policy_load(blob, blob_len, NULL) == SWP_STATUS_INVALID_ARGUMENT);

    /* The golden blob and records: the same bits as the Rust host. */
    CHECK(swp_policy_load(blob, blob_len, &policy) == SWP_STATUS_OK);
    size_t rec = 4 * (SWP_OBS_DIM + 1);
    char line[64], *cursor = expected;
    for (size_t r = 0; r * rec < in_len; r++) {
        uint32_t group;
        memcpy(obs, inputs + r * rec, 4 * SWP_OBS_DIM);
        memcpy(&group, inputs + r * rec + 4 * SWP_OBS_DIM, 4);
        CHECK(swp_act(&policy, obs, group, &scratch, action) == SWP_STATUS_OK);
        snprintf(line, sizeof line, "%08x %08x\n", bits(action[0]), bits(action[1]));
        CHECK(strncmp(cursor, line, strlen(line)) == 0);
        cursor += strlen(line);
    }

    /* Encode an observation from raw states and act on it. */
    SwpObsScale scale = {100.0f, 10.0f, 30.0f, 50.0f};
    SwpUav ego = {50.0f, 50.0f, 1.0f, 0.0f, 0.75f};
    SwpUav others[2] = {{60.0f, 50.0f, 0.0f, 0.0f, 1.0f}, {90.0f, 90.0f, 0.0f, 0.0f, 1.0f}};
    float faults[4] = {55.0f, 60.0f, 5.0f, 5.0f};
    SwpZone zone = {20.0f, 40.0f, 30.0f, 60.0f};
    CHECK(swp_encode(&scale, &ego, others, 2, faults, 2, &zone, 1, obs) == SWP_STATUS_OK);
    CHECK(obs[0] == 0.0f && obs[1] == 0.0f && obs[4] == 0.5f);
    CHECK(obs[5] == 1.0f && fabsf(obs[6] - 0.2f) < 1e-6f); /* neighbour 10 m east */
    CHECK(obs[25] == 1.0f);                                 /* one fault in range */
    CHECK(obs[40] == 1.0f && fabsf(obs[41] + 20.0f / 30.0f) < 1e-6f); /* zone 20 m west */
    CHECK(swp_encode(&scale, &ego, NULL, 3, faults, 2, &zone, 1, obs) == SWP_STATUS_INVALID_ARGUMENT);
    /* The policy's own encoder: the golden policy reads no fault claims. */
    float obs_p[SWP_OBS_DIM];
    CHECK(swp_policy_encode(&policy, &scale, &ego, others, 2, faults, 2, &zone, 1, obs_p) == SWP_STATUS_OK);
    CHECK(memcmp(obs, obs_p, sizeof obs_p) == 0);
    SwpPolicy none;
    memset(&none, 0, sizeof none);
    CHECK(swp_policy_encode(&none, &scale, &ego, others, 2, faults, 2, &zone, 1, obs_p) == SWP_STATUS_NOT_LOADED);
    CHECK(swp_policy_encode(NULL, &scale, &ego, others, 2, faults, 2, &zone, 1, obs_p) == SWP_STATUS_INVALID_ARGUMENT);
    CHECK(swp_act(&policy, obs, 1, &scratch, action) == SWP_STATUS_OK);
    CHECK(action[0] >= -1.0f && action[0] <= 1.0f && action[1] >= 0.0f && action[1] <= 1.0f);
    CHECK(swp_act(&policy, NULL, 1, &scratch, action) == SWP_STATUS_INVALID_ARGUMENT);

    /* A feed-forward policy carries no state; swp_step equals swp_act. */
    static SwpState state;
    uint32_t state_len = 99;
    CHECK(swp_policy_state_len(&policy, &state_len) == SWP_STATUS_OK && state_len == 0);
    CHECK(swp_state_reset(&state) == SWP_STATUS_OK);
    float stepped[SWP_ACTION_DIM];
    CHECK(swp_step(&policy, obs, 1, &scratch, &state, stepped) == SWP_STATUS_OK);
    CHECK(memcmp(stepped, action, sizeof action) == 0);
    CHECK(swp_step(&policy, obs, 1, &scratch, NULL, stepped) == SWP_STATUS_INVALID_ARGUMENT);
    CHECK(swp_state_reset(NULL) == SWP_STATUS_INVALID_ARGUMENT);
    CHECK(swp_policy_state_len(&none, &state_len) == SWP_STATUS_NOT_LOADED);

    /* The recurrent golden blob: one state per UAV, reset at each sequence
       start (every 8 records), the same bits as the Rust host. */
    size_t rblob_len = 0, rexp_len = 0;
    snprintf(path, sizeof path, "%s/recurrent.blob", argv[1]);
    unsigned char *rblob = read_file(path, &rblob_len);
    snprintf(path, sizeof path, "%s/recurrent_expected.txt", argv[1]);
    char *rexpected = (char *)read_file(path, &rexp_len);
    if (!rblob || !rexpected) { fprintf(stderr, "cannot read recurrent golden files\n"); return 2; }
    static SwpPolicy recurrent;
    CHECK(swp_policy_load(rblob, rblob_len, &recurrent) == SWP_STATUS_OK);
    CHECK(swp_policy_state_len(&recurrent, &state_len) == SWP_STATUS_OK && state_len == 64);
    cursor = rexpected;
    for (size_t r = 0; r * rec < in_len; r++) {
        uint32_t group;
        if (r % 8 == 0) CHECK(swp_state_reset(&state) == SWP_STATUS_OK);
        memcpy(obs, inputs + r * rec, 4 * SWP_OBS_DIM);
        memcpy(&group, inputs + r * rec + 4 * SWP_OBS_DIM, 4);
        CHECK(swp_step(&recurrent, obs, group, &scratch, &state, action) == SWP_STATUS_OK);
        snprintf(line, sizeof line, "%08x %08x\n", bits(action[0]), bits(action[1]));
        CHECK(strncmp(cursor, line, strlen(line)) == 0);
        cursor += strlen(line);
    }

    free(rblob);
    free(rexpected);
    free(flipped);
    free(blob);
    free(inputs);
    free(expected);
    if (failures) { fprintf(stderr, "capi_test: %d checks failed\n", failures); return 1; }
    printf("capi_test: all checks passed\n");
    return 0;
}
