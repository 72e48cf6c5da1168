/*
 * QEMU TCG plugin: counts guest instructions executed between two addresses.
 *
 *   -plugin ./insn_count.so,start=0xADDR,end=0xADDR,out=FILE[,hist=FILE]
 *
 * With hist=, the counted instructions are also written per address
 * ("ADDR COUNT" lines, code below 1 MiB), for a per-function profile.
 *
 * Counting turns on when the instruction at `start` executes (it is counted)
 * and off when the instruction at `end` executes (it is not). Each on/off
 * pair is one window. At exit, FILE gets "instructions N\nwindows W\n".
 * Bit 0 of the addresses (the Thumb bit of Arm symbols) is ignored.
 *
 * QEMU ships no development header for its plugin API on Debian, so the
 * few declarations used are stated below, as documented for the QEMU 7.2
 * plugin API (QEMU_PLUGIN_VERSION 1).
 */
#include <inttypes.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t qemu_info_t;
struct qemu_plugin_tb;
struct qemu_plugin_insn;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS, QEMU_PLUGIN_CB_R_REGS, QEMU_PLUGIN_CB_RW_REGS };
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void *userdata);
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);

void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
struct qemu_plugin_insn *qemu_plugin_tb_get_insn(const struct qemu_plugin_tb *tb, size_t idx);
uint64_t qemu_plugin_insn_vaddr(const struct qemu_plugin_insn *insn);
void qemu_plugin_register_vcpu_insn_exec_cb(struct qemu_plugin_insn *insn, qemu_plugin_vcpu_udata_cb_t cb,
                                            enum qemu_plugin_cb_flags flags, void *userdata);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void *userdata);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

static uint64_t start_addr, end_addr;
static uint64_t counted, windows;
static bool counting;
static char out_path[4096];
static char hist_path[4096];
#define HIST_HALFWORDS (1u << 19) /* 1 MiB of Thumb code */
static uint64_t *hist;

static void on_insn(unsigned int vcpu, void *udata)
{
    (void)vcpu;
    uint64_t pc = (uint64_t)(uintptr_t)udata;
    if (pc == start_addr) {
        counting = true;
    } else if (pc == end_addr && counting) {
        counting = false;
        windows++;
    }
    if (counting) {
        counted++;
        if (hist && pc / 2 < HIST_HALFWORDS) {
            hist[pc / 2]++;
        }
    }
}

static void on_tb(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    (void)id;
    size_t n = qemu_plugin_tb_n_insns(tb);
    for (size_t i = 0; i < n; i++) {
        struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        uint64_t pc = qemu_plugin_insn_vaddr(insn);
        qemu_plugin_register_vcpu_insn_exec_cb(insn, on_insn, QEMU_PLUGIN_CB_NO_REGS, (void *)(uintptr_t)pc);
    }
}

static void at_exit(qemu_plugin_id_t id, void *udata)
{
    (void)id;
    (void)udata;
    FILE *f = fopen(out_path, "w");
    if (f) {
        fprintf(f, "instructions %" PRIu64 "\nwindows %" PRIu64 "\n", counted, windows);
        fclose(f);
    }
    if (hist && hist_path[0]) {
        FILE *h = fopen(hist_path, "w");
        if (h) {
            for (uint64_t i = 0; i < HIST_HALFWORDS; i++) {
                if (hist[i]) {
                    fprintf(h, "%" PRIx64 " %" PRIu64 "\n", i * 2, hist[i]);
                }
            }
            fclose(h);
        }
    }
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info,
                                                               int argc, char **argv)
{
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "start=", 6) == 0) {
            start_addr = strtoull(argv[i] + 6, NULL, 0) & ~(uint64_t)1;
        } else if (strncmp(argv[i], "end=", 4) == 0) {
            end_addr = strtoull(argv[i] + 4, NULL, 0) & ~(uint64_t)1;
        } else if (strncmp(argv[i], "hist=", 5) == 0) {
            snprintf(hist_path, sizeof hist_path, "%s", argv[i] + 5);
            hist = calloc(HIST_HALFWORDS, sizeof *hist);
            if (!hist) return -1;
        } else if (strncmp(argv[i], "out=", 4) == 0) {
            snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
        } else {
            fprintf(stderr, "insn_count: unknown argument %s\n", argv[i]);
            return -1;
        }
    }
    if (!start_addr || !end_addr || !out_path[0]) {
        fprintf(stderr, "insn_count: need start=, end= and out=\n");
        return -1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_tb);
    qemu_plugin_register_atexit_cb(id, at_exit, NULL);
    return 0;
}
