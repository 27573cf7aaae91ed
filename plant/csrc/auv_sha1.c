/* SHA-1 after FIPS 180-4 section 6.1, and the name-based UUID of RFC 4122 section 4.3. */
#include "auv_sha1.h"

#include <stdio.h>
#include <string.h>

static uint32_t rol(uint32_t x, int k) { return (x << k) | (x >> (32 - k)); }

static void compress(uint32_t h[5], const unsigned char b[64]) {
    uint32_t w[80];
    for (int t = 0; t < 16; t++)
        w[t] = (uint32_t)b[4 * t] << 24 | (uint32_t)b[4 * t + 1] << 16 | (uint32_t)b[4 * t + 2] << 8 | b[4 * t + 3];
    for (int t = 16; t < 80; t++) w[t] = rol(w[t - 3] ^ w[t - 8] ^ w[t - 14] ^ w[t - 16], 1);
    uint32_t a = h[0], bb = h[1], c = h[2], d = h[3], e = h[4];
    for (int t = 0; t < 80; t++) {
        uint32_t f, k;
        if (t < 20) { f = (bb & c) | (~bb & d); k = 0x5A827999u; }
        else if (t < 40) { f = bb ^ c ^ d; k = 0x6ED9EBA1u; }
        else if (t < 60) { f = (bb & c) | (bb & d) | (c & d); k = 0x8F1BBCDCu; }
        else { f = bb ^ c ^ d; k = 0xCA62C1D6u; }
        uint32_t tmp = rol(a, 5) + f + e + k + w[t];
        e = d; d = c; c = rol(bb, 30); bb = a; a = tmp;
    }
    h[0] += a; h[1] += bb; h[2] += c; h[3] += d; h[4] += e;
}

void auv_sha1_init(auv_sha1 *c) {
    static const uint32_t h0[5] = {0x67452301u, 0xEFCDAB89u, 0x98BADCFEu, 0x10325476u, 0xC3D2E1F0u};
    memcpy(c->h, h0, sizeof h0);
    c->length = 0;
    c->used = 0;
}

void auv_sha1_update(auv_sha1 *c, const void *data, size_t n) {
    const unsigned char *p = data;
    c->length += n;
    while (n > 0) {
        size_t take = 64 - c->used < n ? 64 - c->used : n;
        memcpy(c->block + c->used, p, take);
        c->used += take; p += take; n -= take;
        if (c->used == 64) { compress(c->h, c->block); c->used = 0; }
    }
}

void auv_sha1_final(auv_sha1 *c, unsigned char digest[20]) {
    uint64_t bits = c->length * 8;
    unsigned char pad = 0x80, zero = 0, len[8];
    auv_sha1_update(c, &pad, 1);
    while (c->used != 56) auv_sha1_update(c, &zero, 1);
    for (int i = 0; i < 8; i++) len[i] = (unsigned char)(bits >> (56 - 8 * i));
    auv_sha1_update(c, len, 8);
    for (int i = 0; i < 5; i++) {
        digest[4 * i] = (unsigned char)(c->h[i] >> 24); digest[4 * i + 1] = (unsigned char)(c->h[i] >> 16);
        digest[4 * i + 2] = (unsigned char)(c->h[i] >> 8); digest[4 * i + 3] = (unsigned char)c->h[i];
    }
}

void auv_uuid5(const unsigned char ns[16], const void *name, size_t n, char out[39]) {
    auv_sha1 c;
    unsigned char d[20];
    auv_sha1_init(&c);
    auv_sha1_update(&c, ns, 16);
    auv_sha1_update(&c, name, n);
    auv_sha1_final(&c, d);
    d[6] = (unsigned char)((d[6] & 0x0F) | 0x50); /* version 5 */
    d[8] = (unsigned char)((d[8] & 0x3F) | 0x80); /* RFC 4122 variant */
    snprintf(out, 39, "{%02x%02x%02x%02x-%02x%02x-%02x%02x-%02x%02x-%02x%02x%02x%02x%02x%02x}",
             d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], d[10], d[11], d[12], d[13], d[14], d[15]);
}

static int hex(char ch) {
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

int auv_uuid_parse(const char *text, unsigned char out[16]) {
    const char *p = text;
    int braced = *p == '{', k = 0;
    if (braced) p++;
    for (int i = 0; i < 36; i++, p++) {
        if (i == 8 || i == 13 || i == 18 || i == 23) { if (*p != '-') return -1; continue; }
        int v = hex(*p);
        if (v < 0) return -1;
        if (k % 2 == 0) out[k / 2] = (unsigned char)(v << 4); else out[k / 2] |= (unsigned char)v;
        k++;
    }
    if (braced && *p++ != '}') return -1;
    return *p == 0 ? 0 : -1;
}
