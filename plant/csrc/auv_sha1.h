/* SHA-1 (FIPS 180-4), for the FMU's name-based GUID (RFC 4122 version 5 UUID) and the checksum of
 * serialised FMU states. Neither is a security boundary: SHA-1 is what RFC 4122 names. */
#ifndef MAPLESS_AUV_SHA1_H
#define MAPLESS_AUV_SHA1_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    uint32_t h[5];
    uint64_t length;          /* bytes hashed so far */
    unsigned char block[64];
    size_t used;              /* bytes waiting in block */
} auv_sha1;

void auv_sha1_init(auv_sha1 *c);
void auv_sha1_update(auv_sha1 *c, const void *data, size_t n);
void auv_sha1_final(auv_sha1 *c, unsigned char digest[20]);

/* The RFC 4122 section 4.3 version 5 UUID of `name` in the namespace `ns` (16 bytes), written as
 * "{xxxxxxxx-xxxx-xxxx-xxxx-xxxxxxxxxxxx}" (39 bytes with the terminating 0). */
void auv_uuid5(const unsigned char ns[16], const void *name, size_t n, char out[39]);

/* Parses "{8-4-4-4-12}" (braces optional) into 16 bytes; 0 on success, -1 otherwise. */
int auv_uuid_parse(const char *text, unsigned char out[16]);

#endif
