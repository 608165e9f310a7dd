#include "json.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    json_doc_t *doc;
    size_t pos;
} parser_t;

static void skip_ws(parser_t *p)
{
    while (p->pos < p->doc->len) {
        char c = p->doc->text[p->pos];
        if (c != ' ' && c != '\n' && c != '\r' && c != '\t') {
            break;
        }
        p->pos++;
    }
}

static int new_tok(parser_t *p, json_type_t type)
{
    if (p->doc->count >= p->doc->cap) {
        return -1;
    }
    int i = (int)p->doc->count++;
    json_tok_t *t = &p->doc->toks[i];
    t->type = type;
    t->start = (uint32_t)p->pos;
    t->end = (uint32_t)p->pos;
    t->size = 0;
    t->next = 0;
    return i;
}

static bool parse_value(parser_t *p, int depth);

static bool parse_string(parser_t *p)
{
    /* at the opening quote */
    int t = new_tok(p, JSON_STRING);
    if (t < 0) {
        return false;
    }
    p->pos++;
    p->doc->toks[t].start = (uint32_t)p->pos;
    while (p->pos < p->doc->len) {
        char c = p->doc->text[p->pos];
        if (c == '\\') {
            p->pos += 2;
            continue;
        }
        if (c == '"') {
            p->doc->toks[t].end = (uint32_t)p->pos;
            p->pos++;
            p->doc->toks[t].next = p->doc->count;
            return true;
        }
        p->pos++;
    }
    return false;
}

static bool parse_container(parser_t *p, int depth, bool object)
{
    int t = new_tok(p, object ? JSON_OBJECT : JSON_ARRAY);
    if (t < 0) {
        return false;
    }
    char close = object ? '}' : ']';
    p->pos++;
    skip_ws(p);
    if (p->pos < p->doc->len && p->doc->text[p->pos] == close) {
        p->pos++;
    } else {
        for (;;) {
            skip_ws(p);
            if (object) {
                if (p->pos >= p->doc->len || p->doc->text[p->pos] != '"' || !parse_string(p)) {
                    return false;
                }
                skip_ws(p);
                if (p->pos >= p->doc->len || p->doc->text[p->pos] != ':') {
                    return false;
                }
                p->pos++;
            }
            if (!parse_value(p, depth + 1)) {
                return false;
            }
            p->doc->toks[t].size++;
            skip_ws(p);
            if (p->pos >= p->doc->len) {
                return false;
            }
            char c = p->doc->text[p->pos++];
            if (c == close) {
                break;
            }
            if (c != ',') {
                return false;
            }
        }
    }
    p->doc->toks[t].end = (uint32_t)p->pos;
    p->doc->toks[t].next = p->doc->count;
    return true;
}

static bool parse_value(parser_t *p, int depth)
{
    if (depth > 32) {
        return false;
    }
    skip_ws(p);
    if (p->pos >= p->doc->len) {
        return false;
    }
    char c = p->doc->text[p->pos];
    if (c == '{' || c == '[') {
        return parse_container(p, depth, c == '{');
    }
    if (c == '"') {
        return parse_string(p);
    }
    static const struct {
        const char *word;
        json_type_t type;
    } words[] = {{"null", JSON_NULL}, {"true", JSON_BOOL}, {"false", JSON_BOOL}};
    for (size_t i = 0; i < sizeof words / sizeof words[0]; i++) {
        size_t n = strlen(words[i].word);
        if (p->doc->len - p->pos >= n && memcmp(p->doc->text + p->pos, words[i].word, n) == 0) {
            int t = new_tok(p, words[i].type);
            if (t < 0) {
                return false;
            }
            p->pos += n;
            p->doc->toks[t].end = (uint32_t)p->pos;
            p->doc->toks[t].next = p->doc->count;
            return true;
        }
    }
    int t = new_tok(p, JSON_NUMBER);
    if (t < 0) {
        return false;
    }
    while (p->pos < p->doc->len && strchr("+-0123456789.eE", p->doc->text[p->pos]) != NULL) {
        p->pos++;
    }
    p->doc->toks[t].end = (uint32_t)p->pos;
    p->doc->toks[t].next = p->doc->count;
    return p->doc->toks[t].end > p->doc->toks[t].start;
}

bool json_parse(json_doc_t *doc, const char *text, size_t len, json_tok_t *toks, uint32_t cap)
{
    doc->text = text;
    doc->len = len;
    doc->toks = toks;
    doc->cap = cap;
    doc->count = 0;
    parser_t p = {doc, 0};
    if (!parse_value(&p, 0)) {
        return false;
    }
    skip_ws(&p);
    return p.pos == len;
}

static bool span_eq(const json_doc_t *doc, int tok, const char *s)
{
    const json_tok_t *t = &doc->toks[tok];
    size_t n = strlen(s);
    return t->end - t->start == n && memcmp(doc->text + t->start, s, n) == 0;
}

int json_get(const json_doc_t *doc, int obj, const char *key)
{
    if (obj < 0 || doc->toks[obj].type != JSON_OBJECT) {
        return -1;
    }
    int k = obj + 1;
    for (uint32_t i = 0; i < doc->toks[obj].size; i++) {
        int v = k + 1;
        if (span_eq(doc, k, key)) {
            return v;
        }
        k = (int)doc->toks[v].next;
    }
    return -1;
}

int json_at(const json_doc_t *doc, int arr, uint32_t i)
{
    if (arr < 0 || doc->toks[arr].type != JSON_ARRAY || i >= doc->toks[arr].size) {
        return -1;
    }
    int e = arr + 1;
    while (i-- > 0) {
        e = (int)doc->toks[e].next;
    }
    return e;
}

bool json_is_null(const json_doc_t *doc, int tok)
{
    return tok >= 0 && doc->toks[tok].type == JSON_NULL;
}

bool json_str_eq(const json_doc_t *doc, int tok, const char *s)
{
    return tok >= 0 && doc->toks[tok].type == JSON_STRING && span_eq(doc, tok, s);
}

bool json_str(const json_doc_t *doc, int tok, char *out, size_t cap)
{
    if (tok < 0 || doc->toks[tok].type != JSON_STRING) {
        return false;
    }
    size_t n = doc->toks[tok].end - doc->toks[tok].start;
    if (n + 1u > cap) {
        return false;
    }
    memcpy(out, doc->text + doc->toks[tok].start, n);
    out[n] = '\0';
    return true;
}

static bool number_text(const json_doc_t *doc, int tok, char *buf, size_t cap)
{
    if (tok < 0 || doc->toks[tok].type != JSON_NUMBER) {
        return false;
    }
    size_t n = doc->toks[tok].end - doc->toks[tok].start;
    if (n + 1u > cap) {
        return false;
    }
    memcpy(buf, doc->text + doc->toks[tok].start, n);
    buf[n] = '\0';
    return strpbrk(buf, ".eE") == NULL; /* integers only */
}

bool json_u64(const json_doc_t *doc, int tok, uint64_t *out)
{
    char buf[32];
    if (!number_text(doc, tok, buf, sizeof buf) || buf[0] == '-') {
        return false;
    }
    char *end;
    errno = 0;
    unsigned long long v = strtoull(buf, &end, 10);
    if (errno != 0 || *end != '\0') {
        return false;
    }
    *out = (uint64_t)v;
    return true;
}

bool json_i64(const json_doc_t *doc, int tok, int64_t *out)
{
    char buf[32];
    if (!number_text(doc, tok, buf, sizeof buf)) {
        return false;
    }
    char *end;
    errno = 0;
    long long v = strtoll(buf, &end, 10);
    if (errno != 0 || *end != '\0') {
        return false;
    }
    *out = (int64_t)v;
    return true;
}

bool json_double(const json_doc_t *doc, int tok, double *out)
{
    if (json_str_eq(doc, tok, "nan")) {
        *out = NAN;
        return true;
    }
    if (json_str_eq(doc, tok, "inf")) {
        *out = INFINITY;
        return true;
    }
    if (json_str_eq(doc, tok, "-inf")) {
        *out = -INFINITY;
        return true;
    }
    if (tok < 0 || doc->toks[tok].type != JSON_NUMBER) {
        return false;
    }
    char buf[64];
    size_t n = doc->toks[tok].end - doc->toks[tok].start;
    if (n + 1u > sizeof buf) {
        return false;
    }
    memcpy(buf, doc->text + doc->toks[tok].start, n);
    buf[n] = '\0';
    char *end;
    *out = strtod(buf, &end);
    return *end == '\0';
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') {
        return c - '0';
    }
    if (c >= 'a' && c <= 'f') {
        return c - 'a' + 10;
    }
    if (c >= 'A' && c <= 'F') {
        return c - 'A' + 10;
    }
    return -1;
}

bool json_hex(const json_doc_t *doc, int tok, uint8_t *out, size_t cap, size_t *len)
{
    if (tok < 0 || doc->toks[tok].type != JSON_STRING) {
        return false;
    }
    const char *s = doc->text + doc->toks[tok].start;
    size_t n = doc->toks[tok].end - doc->toks[tok].start;
    if (n % 2u != 0u || n / 2u > cap) {
        return false;
    }
    for (size_t i = 0; i < n / 2u; i++) {
        int hi = hex_digit(s[2 * i]);
        int lo = hex_digit(s[2 * i + 1]);
        if (hi < 0 || lo < 0) {
            return false;
        }
        out[i] = (uint8_t)(hi << 4 | lo);
    }
    *len = n / 2u;
    return true;
}
