#define _POSIX_C_SOURCE 200809L

#include "vectors.h"

#include <dirent.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_FILES 32
#define TEXT_POOL (4u << 20)
#define TOKEN_POOL (1u << 18)

static char text_pool[TEXT_POOL];
static size_t text_used;
static json_tok_t token_pool[TOKEN_POOL];
static uint32_t tokens_used;
static json_doc_t docs[MAX_FILES];
static int ndocs;

rig_verdict_t verdict_from_name(const char *name)
{
    for (int v = RIG_OK; v < RIG_VERDICT_COUNT; v++) {
        if (strcmp(rig_verdict_name((rig_verdict_t)v), name) == 0) {
            return (rig_verdict_t)v;
        }
    }
    return RIG_PENDING;
}

static int by_name(const void *a, const void *b)
{
    return strcmp((const char *)a, (const char *)b);
}

static int load_vector(const json_doc_t *doc, int tok, const char *file, vector_t *v)
{
    char verdict[32];
    memset(v, 0, sizeof *v);
    v->doc = doc;
    v->tok = tok;
    snprintf(v->file, sizeof v->file, "%s", file);
    if (!json_str(doc, json_get(doc, tok, "name"), v->name, sizeof v->name) ||
        !json_str(doc, json_get(doc, tok, "verdict"), verdict, sizeof verdict)) {
        fprintf(stderr, "%s: a vector without name or verdict\n", file);
        return -1;
    }
    v->verdict = verdict_from_name(verdict);
    if (v->verdict == RIG_PENDING) {
        fprintf(stderr, "%s: %s: unknown verdict %s\n", file, v->name, verdict);
        return -1;
    }
    int m = json_get(doc, tok, "message");
    if (m < 0 || !json_hex(doc, json_get(doc, tok, "uart"), v->uart, sizeof v->uart, &v->uart_len)) {
        fprintf(stderr, "%s: %s: bad message or uart\n", file, v->name);
        return -1;
    }
    if (!json_is_null(doc, m)) {
        if (!json_hex(doc, m, v->message, sizeof v->message, &v->message_len)) {
            fprintf(stderr, "%s: %s: bad message hex\n", file, v->name);
            return -1;
        }
        v->has_message = 1;
    }
    int r = json_get(doc, tok, "reencoded");
    if (r >= 0) {
        if (!json_hex(doc, r, v->expected, sizeof v->expected, &v->expected_len)) {
            return -1;
        }
    } else {
        memcpy(v->expected, v->message, v->message_len);
        v->expected_len = v->message_len;
    }
    return 0;
}

int vectors_load(const char *dir, vector_t *out, int cap)
{
    static char names[MAX_FILES][256];
    int nfiles = 0;
    DIR *d = opendir(dir);
    if (d == NULL) {
        fprintf(stderr, "cannot open %s\n", dir);
        return -1;
    }
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        size_t n = strlen(e->d_name);
        if (n > 5 && strcmp(e->d_name + n - 5, ".json") == 0 && nfiles < MAX_FILES && n < sizeof names[0]) {
            memcpy(names[nfiles++], e->d_name, n + 1);
        }
    }
    closedir(d);
    qsort(names, (size_t)nfiles, sizeof names[0], by_name);

    int count = 0;
    for (int f = 0; f < nfiles; f++) {
        char path[1024];
        snprintf(path, sizeof path, "%s/%s", dir, names[f]);
        FILE *fp = fopen(path, "rb");
        if (fp == NULL) {
            fprintf(stderr, "cannot read %s\n", path);
            return -1;
        }
        char *text = text_pool + text_used;
        size_t len = fread(text, 1, TEXT_POOL - text_used, fp);
        int full = !feof(fp);
        fclose(fp);
        if (full) {
            fprintf(stderr, "%s: larger than the text pool\n", path);
            return -1;
        }
        text_used += len;
        json_doc_t *doc = &docs[ndocs++];
        if (!json_parse(doc, text, len, token_pool + tokens_used, TOKEN_POOL - tokens_used)) {
            fprintf(stderr, "%s: not valid JSON (or the token pool is full)\n", path);
            return -1;
        }
        tokens_used += doc->count;
        int arr = json_get(doc, 0, "vectors");
        if (arr < 0) {
            fprintf(stderr, "%s: no \"vectors\" array\n", path);
            return -1;
        }
        for (uint32_t i = 0; i < doc->toks[arr].size; i++) {
            if (count >= cap || load_vector(doc, json_at(doc, arr, i), names[f], &out[count]) != 0) {
                return -1;
            }
            count++;
        }
    }
    return count;
}
