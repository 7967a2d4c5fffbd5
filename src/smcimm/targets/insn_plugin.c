/* QEMU TCG plugin: executed instructions and executed block sequence of every marked firmware step.
 *
 * A marked step is everything executed after the block of drv_mark_begin and before the block of
 * drv_mark_end (the driver calls them around each step; each is one `bx lr`, a block of its own).
 * Every executed translation block adds its instruction count to the open step and its start address
 * to the step's block sequence; a step's sequence is stored once per distinct sequence (a path), and
 * the step gets the path's index. The counts are those of `qemu-system-arm -singlestep -d
 * exec,nochain` counted between the same markers (instructions skipped by an IT block included: QEMU
 * translates them as no-ops, the cores issue them); a block left early would be counted whole, which
 * only an exception inside a step could cause (the firmware step raises none).
 *
 * Arguments (-plugin insn_plugin.so,begin=ADDR,end=ADDR,counts=FILE,paths=FILE):
 *   begin, end  addresses of drv_mark_begin and drv_mark_end (hex, Thumb bit cleared);
 *   counts      output: per marked step, two little-endian uint32: instructions, path index;
 *   paths       output: per path in index order, uint32 block count n, then n pairs of uint32
 *               (block start address, instructions in the block).
 * Written when QEMU exits. Built with the host C compiler as a shared object; it uses the plugin API
 * of QEMU 7.2 (version 1), declared below: Debian's qemu-system-arm ships no qemu-plugin.h. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* --- The QEMU plugin API, version 1 (QEMU 7.x, include/qemu/qemu-plugin.h), as far as used. --- */
#define QEMU_PLUGIN_EXPORT __attribute__((visibility("default")))
typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t {
    const char *target_name;
    struct {
        int min;
        int cur;
    } version;
    _Bool system_emulation;
    union {
        struct {
            int smp_vcpus;
            int max_vcpus;
        } system;
    };
} qemu_info_t;
struct qemu_plugin_tb;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS, QEMU_PLUGIN_CB_R_REGS, QEMU_PLUGIN_CB_RW_REGS };
typedef void (*qemu_plugin_udata_cb_t)(qemu_plugin_id_t id, void *userdata);
typedef void (*qemu_plugin_vcpu_udata_cb_t)(unsigned int vcpu_index, void *userdata);
typedef void (*qemu_plugin_vcpu_tb_trans_cb_t)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, qemu_plugin_vcpu_tb_trans_cb_t cb);
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb *tb, qemu_plugin_vcpu_udata_cb_t cb,
                                          enum qemu_plugin_cb_flags flags, void *userdata);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
uint64_t qemu_plugin_tb_vaddr(const struct qemu_plugin_tb *tb);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, qemu_plugin_udata_cb_t cb, void *userdata);
QEMU_PLUGIN_EXPORT int qemu_plugin_version = 1;
QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc,
                                           char **argv);
/* --- end of the API --- */

#define MAX_BLOCKS 65536u   /* blocks of one step kept for its path (a step has a few hundred) */
#define TABLE_SIZE 65536u   /* open-addressing table of paths (power of two) */
#define OVERFLOW 0xFFFFFFFFu /* path index of a step with more than MAX_BLOCKS blocks */

typedef struct {
    uint32_t vaddr;
    uint32_t n_insns;
} block;

typedef struct {
    uint64_t hash;
    uint32_t n_blocks, index;
    block *blocks;
} path;

static uint64_t begin_pc, end_pc;
static const char *counts_file, *paths_file;
static int open_step;
static uint64_t step_insns, step_hash;
static uint32_t step_blocks;
static block sequence[MAX_BLOCKS];
static uint32_t *counts; /* pairs (instructions, path index) */
static size_t n_counts, cap_counts;
static path table[TABLE_SIZE];
static path **by_index;
static uint32_t n_paths;

static uint32_t path_index(void) {
    uint64_t slot = step_hash & (TABLE_SIZE - 1u);
    if (step_blocks > MAX_BLOCKS) return OVERFLOW;
    for (;;) {
        path *p = &table[slot];
        if (p->blocks == NULL) {
            if (n_paths + 1u >= TABLE_SIZE) return OVERFLOW;
            p->hash = step_hash;
            p->n_blocks = step_blocks;
            p->blocks = malloc(step_blocks * sizeof(block) + 1u);
            if (p->blocks == NULL) abort();
            memcpy(p->blocks, sequence, step_blocks * sizeof(block));
            p->index = n_paths++;
            by_index = realloc(by_index, n_paths * sizeof *by_index);
            if (by_index == NULL) abort();
            by_index[p->index] = p;
            return p->index;
        }
        if (p->hash == step_hash && p->n_blocks == step_blocks &&
            memcmp(p->blocks, sequence, step_blocks * sizeof(block)) == 0)
            return p->index;
        slot = (slot + 1u) & (TABLE_SIZE - 1u);
    }
}

static void on_block(unsigned int vcpu, void *userdata) {
    const block *b = userdata;
    (void)vcpu;
    if (b->vaddr == begin_pc) {
        open_step = 1;
        step_insns = 0;
        step_blocks = 0;
        step_hash = 1469598103934665603ull; /* FNV-1a */
        return;
    }
    if (!open_step) return;
    if (b->vaddr == end_pc) {
        open_step = 0;
        if (n_counts + 2u > cap_counts) {
            cap_counts = cap_counts ? 2u * cap_counts : 1u << 16;
            counts = realloc(counts, cap_counts * sizeof *counts);
            if (counts == NULL) abort();
        }
        counts[n_counts++] = (uint32_t)step_insns;
        counts[n_counts++] = path_index();
        return;
    }
    step_insns += b->n_insns;
    if (step_blocks < MAX_BLOCKS) sequence[step_blocks] = *b;
    step_blocks++;
    step_hash = (step_hash ^ b->vaddr) * 1099511628211ull;
}

static void on_translation(qemu_plugin_id_t id, struct qemu_plugin_tb *tb) {
    block *b = malloc(sizeof *b); /* lives as long as the translation may run */
    (void)id;
    if (b == NULL) abort();
    b->vaddr = (uint32_t)qemu_plugin_tb_vaddr(tb);
    b->n_insns = (uint32_t)qemu_plugin_tb_n_insns(tb);
    qemu_plugin_register_vcpu_tb_exec_cb(tb, on_block, QEMU_PLUGIN_CB_NO_REGS, b);
}

static void plugin_exit(qemu_plugin_id_t id, void *userdata) {
    FILE *f;
    uint32_t i;
    (void)id;
    (void)userdata;
    f = fopen(counts_file, "wb");
    if (f != NULL) {
        fwrite(counts, sizeof *counts, n_counts, f);
        fclose(f);
    }
    f = fopen(paths_file, "wb");
    if (f != NULL) {
        for (i = 0; i < n_paths; ++i) {
            fwrite(&by_index[i]->n_blocks, sizeof(uint32_t), 1, f);
            fwrite(by_index[i]->blocks, sizeof(block), by_index[i]->n_blocks, f);
        }
        fclose(f);
    }
}

QEMU_PLUGIN_EXPORT int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t *info, int argc,
                                           char **argv) {
    int i;
    (void)info;
    for (i = 0; i < argc; ++i) {
        if (strncmp(argv[i], "begin=", 6) == 0) begin_pc = strtoull(argv[i] + 6, NULL, 16);
        else if (strncmp(argv[i], "end=", 4) == 0) end_pc = strtoull(argv[i] + 4, NULL, 16);
        else if (strncmp(argv[i], "counts=", 7) == 0) counts_file = argv[i] + 7;
        else if (strncmp(argv[i], "paths=", 6) == 0) paths_file = argv[i] + 6;
        else {
            fprintf(stderr, "insn_plugin: unknown argument %s\n", argv[i]);
            return 1;
        }
    }
    if (!begin_pc || !end_pc || counts_file == NULL || paths_file == NULL) {
        fprintf(stderr, "insn_plugin: begin, end, counts and paths are required\n");
        return 1;
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_translation);
    qemu_plugin_register_atexit_cb(id, plugin_exit, NULL);
    return 0;
}
