/*
 * h3table_check: load a dfdcal h3 table (docs/table-format.md, format 1.x, up to 1.1) with
 * libhdf5 alone, check the spec's MUSTs (the content hash of section 5.1 included), and
 * print the kernel sums.
 *
 *   h3table_check TABLE.h5     exit 0: valid; exit 1: refused (violations listed, one line
 *                              each, "VIOLATION: ..."); exit 2: usage
 *   h3table_check --sha256 F   the SHA-256 of the bytes of F (like sha256sum; for the
 *                              source_sha256 of a psf.h5, and to test the SHA-256 below)
 *
 * It is deliberately independent of dfdcal: everything it knows comes from the spec. It is
 * written to be safe on any input file (README.md, "Limits and safety"): every HDF5 call is
 * checked, every attribute's class and shape is checked before it is read, every dataset's
 * type, shape, layout and filters are checked from its metadata and the resource limits
 * below are applied before anything is allocated, soft and external links at the names the
 * spec defines are refused (never followed). Unknown objects are opened only to put them
 * into the content hash of a file that carries one (section 5.1 covers every object).
 * Build: `make` (uses h5cc) or `cc h3table_check.c -lhdf5 -lm`.
 */
#define _POSIX_C_SOURCE 200809L   /* strdup, stat */
#include <hdf5.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <errno.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

/* ---- limits (README.md): a table beyond them is refused before anything is read ---- */
#define MAX_ENTRIES 65536                  /* K; the writer's default is 64 */
#define MAX_KERNEL 1001                    /* k and m (odd); build-table recommends <= ~201 */
#define MAX_TOTAL_BYTES (1024ull << 20)    /* all datasets read together: 1 GiB */
#define MAX_CHUNK_BYTES (64ull << 20)      /* one chunk (HDF5 allocates it whole): 64 MiB */
#define MAX_STRING 65536                   /* a fixed-length string attribute, bytes */
#define MAX_SECONDS 300                    /* the whole check (1 GiB reads in ~10 s) */
#define MAX_OBJECTS 65536                  /* objects visited by the content hash (each path) */
#define MAX_ATTRS 4096                     /* attributes of one object, links of one group */
#define MAX_DEPTH 64                       /* group nesting (hard links may form cycles) */
#define MAX_ATTR_BYTES (16ull << 20)       /* one attribute's value, hashed */
#define MAX_ADDRESS_SPACE (2048ull << 20)  /* the check process: the datasets + 1 GiB */
#define SUM_TOLERANCE 1e-4                 /* spec section 4: |sum - 1| <= 1e-4 in float64 */
#define FORMAT_MAJOR 1
#define FORMAT_VERSION "1.1"

#if defined(__GNUC__)
#define PRINTF_LIKE __attribute__((format(printf, 1, 2)))
#else
#define PRINTF_LIKE
#endif

static int violations = 0;

static void PRINTF_LIKE violation(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fputs("VIOLATION: ", stdout);
    vprintf(fmt, ap);
    fputc('\n', stdout);
    va_end(ap);
    violations++;
}

/* A file's string made printable on one line (at most 80 characters shown). */
static const char *shown(const char *s)
{
    static char out[4][128];
    static int slot = 0;
    char *o = out[slot = (slot + 1) % 4];
    size_t j = 0;
    for (; *s && j < 80; s++) {
        unsigned char c = (unsigned char)*s;
        if (c >= 0x20 && c < 0x7f) o[j++] = (char)c;
        else j += (size_t)snprintf(o + j, 8, "\\x%02x", c);
    }
    if (*s) { memcpy(o + j, "...", 3); j += 3; }
    o[j] = 0;
    return o;
}

/* ---- SHA-256 (FIPS 180-4), for the table_id check ---------------------------------- */
typedef struct { uint32_t h[8]; uint64_t len; unsigned char buf[64]; size_t n; } sha256_ctx;

static const uint32_t K256[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))

static void sha256_block(sha256_ctx *c, const unsigned char *p)
{
    uint32_t w[64], a, b, d, e, f, g, h, cc, t1, t2;
    int i;
    for (i = 0; i < 16; i++)
        w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 | (uint32_t)p[4 * i + 2] << 8 | p[4 * i + 3];
    for (i = 16; i < 64; i++) {
        uint32_t s0 = ROR(w[i - 15], 7) ^ ROR(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = ROR(w[i - 2], 17) ^ ROR(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = c->h[0]; b = c->h[1]; cc = c->h[2]; d = c->h[3]; e = c->h[4]; f = c->h[5]; g = c->h[6]; h = c->h[7];
    for (i = 0; i < 64; i++) {
        t1 = h + (ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25)) + ((e & f) ^ (~e & g)) + K256[i] + w[i];
        t2 = (ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22)) + ((a & b) ^ (a & cc) ^ (b & cc));
        h = g; g = f; f = e; e = d + t1; d = cc; cc = b; b = a; a = t1 + t2;
    }
    c->h[0] += a; c->h[1] += b; c->h[2] += cc; c->h[3] += d;
    c->h[4] += e; c->h[5] += f; c->h[6] += g; c->h[7] += h;
}

static void sha256_init(sha256_ctx *c)
{
    static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                   0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
    memcpy(c->h, h0, sizeof h0);
    c->len = 0;
    c->n = 0;
}

static void sha256_update(sha256_ctx *c, const void *data, size_t len)
{
    const unsigned char *p = data;
    c->len += len;
    while (len) {
        size_t take = 64 - c->n < len ? 64 - c->n : len;
        if (c->n == 0 && len >= 64) {            /* whole blocks straight from the input */
            sha256_block(c, p);
            p += 64;
            len -= 64;
            continue;
        }
        memcpy(c->buf + c->n, p, take);
        c->n += take;
        p += take;
        len -= take;
        if (c->n == 64) { sha256_block(c, c->buf); c->n = 0; }
    }
}

static void sha256_hex(sha256_ctx *c, char out[65])
{
    uint64_t bits = c->len * 8;
    unsigned char pad = 0x80, zero = 0, lenb[8];
    int i;
    sha256_update(c, &pad, 1);
    while (c->n != 56) sha256_update(c, &zero, 1);
    for (i = 0; i < 8; i++) lenb[i] = (unsigned char)(bits >> (56 - 8 * i));
    sha256_update(c, lenb, 8);
    for (i = 0; i < 8; i++) snprintf(out + 8 * i, 9, "%08x", (unsigned)c->h[i]);
    out[64] = 0;
}

/* The section-5 byte strings: values as little-endian IEEE-754 on any host. */
static void sha256_f64le(sha256_ctx *c, const double *v, size_t n)
{
    unsigned char b[8];
    size_t i;
    int j;
    for (i = 0; i < n; i++) {
        uint64_t u;
        memcpy(&u, &v[i], 8);
        for (j = 0; j < 8; j++) b[j] = (unsigned char)(u >> (8 * j));
        sha256_update(c, b, 8);
    }
}

static void sha256_f32le(sha256_ctx *c, const float *v, size_t n)
{
    unsigned char b[4];
    size_t i;
    int j;
    for (i = 0; i < n; i++) {
        uint32_t u;
        memcpy(&u, &v[i], 4);
        for (j = 0; j < 4; j++) b[j] = (unsigned char)(u >> (8 * j));
        sha256_update(c, b, 4);
    }
}

/* ---- objects: only hard links at the names the spec defines are followed ----------- */

/* Opens `name` (a root-level name the spec defines) if it is a hard link to an object of
 * `want` (H5I_GROUP or H5I_DATASET). 0: absent; -1: refused (reported); else the id. */
static hid_t open_known(hid_t file, const char *name, H5I_type_t want)
{
    H5L_info_t li;
    htri_t ex = H5Lexists(file, name, H5P_DEFAULT);
    if (ex == 0) return 0;
    if (ex < 0 || H5Lget_info(file, name, &li, H5P_DEFAULT) < 0) {
        violation("%s: its link cannot be read (corrupted file)", name);
        return -1;
    }
    if (li.type != H5L_TYPE_HARD) {
        violation("%s is a %s link: refused (the spec's objects MUST be stored in the file itself)",
                  name, li.type == H5L_TYPE_SOFT ? "soft" : li.type == H5L_TYPE_EXTERNAL ? "external" : "user-defined");
        return -1;
    }
    hid_t o = H5Oopen(file, name, H5P_DEFAULT);
    if (o < 0) { violation("%s cannot be opened (corrupted file)", name); return -1; }
    if (H5Iget_type(o) != want) {
        violation("%s MUST be a %s", name, want == H5I_GROUP ? "group" : "dataset");
        H5Oclose(o);
        return -1;
    }
    return o;
}

/* ---- attributes: class and shape checked before reading ---------------------------- */

/* Opens attribute `name` of `obj` if it exists and is scalar. 0: absent (reported when
 * required); -1: refused (reported); else the attribute id. */
static hid_t open_attr(hid_t obj, const char *where, const char *name, int required)
{
    htri_t ex = H5Aexists(obj, name);
    if (ex == 0) {
        if (required) violation("%s attribute %s is missing", where, name);
        return 0;
    }
    hid_t a = ex < 0 ? -1 : H5Aopen(obj, name, H5P_DEFAULT);
    if (a < 0) { violation("%s attribute %s cannot be read (corrupted file)", where, name); return -1; }
    hid_t sp = H5Aget_space(a);
    H5S_class_t sc = sp < 0 ? H5S_NO_CLASS : H5Sget_simple_extent_type(sp);
    if (sp >= 0) H5Sclose(sp);
    if (sc != H5S_SCALAR) {
        violation("%s attribute %s MUST be a scalar (it is %s)", where, name,
                  sc == H5S_SIMPLE ? "an array" : sc == H5S_NULL ? "empty" : "unreadable");
        H5Aclose(a);
        return -1;
    }
    return a;
}

/* A scalar string attribute (variable or fixed length, ASCII or UTF-8) as a new C string
 * (free it); NULL if absent or refused (reported). */
static char *get_str(hid_t obj, const char *where, const char *name, int required)
{
    hid_t a = open_attr(obj, where, name, required);
    if (a <= 0) return NULL;
    char *out = NULL;
    hid_t ft = H5Aget_type(a);
    htri_t vl = ft < 0 ? -1 : H5Tis_variable_str(ft);
    H5T_cset_t cs = ft < 0 ? H5T_CSET_ERROR : H5Tget_cset(ft);
    if (ft < 0 || H5Tget_class(ft) != H5T_STRING || vl < 0 || (cs != H5T_CSET_ASCII && cs != H5T_CSET_UTF8)) {
        violation("%s attribute %s MUST be an ASCII or UTF-8 string", where, name);
    } else if (vl > 0) {
        char *s = NULL;
        hid_t mt = H5Tcopy(H5T_C_S1);
        if (mt >= 0 && H5Tset_size(mt, H5T_VARIABLE) >= 0 && H5Tset_cset(mt, cs) >= 0 &&
            H5Aread(a, mt, &s) >= 0) {
            out = strdup(s ? s : "");
            if (s) H5free_memory(s);
            if (!out) violation("%s attribute %s: out of memory", where, name);
        } else {
            violation("%s attribute %s cannot be read (corrupted file)", where, name);
        }
        if (mt >= 0) H5Tclose(mt);
    } else {
        size_t n = H5Tget_size(ft), len;
        char *tmp = n > 0 && n <= MAX_STRING ? calloc(n + 1, 1) : NULL;
        if (n == 0 || n > MAX_STRING)
            violation("%s attribute %s declares %zu bytes (limit %d)", where, name, n, MAX_STRING);
        else if (!tmp)
            violation("%s attribute %s: out of memory", where, name);
        else if (H5Aread(a, ft, tmp) < 0)
            violation("%s attribute %s cannot be read (corrupted file)", where, name);
        else {
            for (len = n; len > 0 && tmp[len - 1] == 0; len--) {}
            if (memchr(tmp, 0, len)) violation("%s attribute %s contains a NUL byte", where, name);
            else { out = tmp; tmp = NULL; }
        }
        free(tmp);
    }
    if (ft >= 0) H5Tclose(ft);
    H5Aclose(a);
    return out;
}

/* A scalar integer or float attribute (an integer if `integer`) converted to float64; 1 if read. */
static int get_number(hid_t obj, const char *where, const char *name, double *v, int integer)
{
    hid_t a = open_attr(obj, where, name, 1);
    if (a <= 0) return 0;
    hid_t ft = H5Aget_type(a);
    H5T_class_t cl = ft < 0 ? H5T_NO_CLASS : H5Tget_class(ft);
    int ok = 0;
    if (integer && cl != H5T_INTEGER)
        violation("%s attribute %s MUST be an HDF5 integer", where, name);
    else if (cl != H5T_FLOAT && cl != H5T_INTEGER)
        violation("%s attribute %s MUST be a number (an HDF5 integer or float)", where, name);
    else if (H5Aread(a, H5T_NATIVE_DOUBLE, v) < 0)
        violation("%s attribute %s cannot be read as a number", where, name);
    else
        ok = 1;
    if (ft >= 0) H5Tclose(ft);
    H5Aclose(a);
    return ok;
}

static int get_num(hid_t obj, const char *where, const char *name, double *v)
{
    return get_number(obj, where, name, v, 0);
}

/* Presence and type (string) of an attribute whose value is not interpreted. */
static void need_str(hid_t obj, const char *where, const char *name)
{
    free(get_str(obj, where, name, 1));
}

/* ---- root attributes: syntax of section 3 ------------------------------------------ */

static int ndigits(const char *s, int n)
{
    int i;
    for (i = 0; i < n; i++) if (s[i] < '0' || s[i] > '9') return 0;
    return 1;
}

static int num(const char *s, int n)
{
    int v = 0, i;
    for (i = 0; i < n; i++) v = 10 * v + (s[i] - '0');
    return v;
}

/* YYYY-MM-DDTHH:MM:SS[.fraction]Z with ASCII digits and a real calendar date. */
static int is_utc(const char *s)
{
    static const int mdays[12] = {31, 29, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31};
    if (strlen(s) < 20 || !ndigits(s, 4) || s[4] != '-' || !ndigits(s + 5, 2) || s[7] != '-' ||
        !ndigits(s + 8, 2) || s[10] != 'T' || !ndigits(s + 11, 2) || s[13] != ':' ||
        !ndigits(s + 14, 2) || s[16] != ':' || !ndigits(s + 17, 2))
        return 0;
    const char *p = s + 19;
    if (*p == '.') {
        if (!(p[1] >= '0' && p[1] <= '9')) return 0;
        for (p++; *p >= '0' && *p <= '9'; p++) {}
    }
    if (strcmp(p, "Z") != 0) return 0;
    int y = num(s, 4), mo = num(s + 5, 2), d = num(s + 8, 2);
    int leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    if (mo < 1 || mo > 12 || d < 1 || d > mdays[mo - 1] || (mo == 2 && d == 29 && !leap)) return 0;
    return num(s + 11, 2) <= 23 && num(s + 14, 2) <= 59 && num(s + 17, 2) <= 60;
}

static int is_hex64(const char *s)
{
    int i;
    for (i = 0; i < 64; i++)
        if (!((s[i] >= '0' && s[i] <= '9') || (s[i] >= 'a' && s[i] <= 'f'))) return 0;
    return s[64] == 0;
}

/* Minor version of the file (section 3.1: from 1 on, the content hash is required). */
static long minor_version = 0;

/* Major version of "MAJOR.MINOR" (ASCII decimal digits), both capped at 1e9 (the minor
 * stored in *minor); -1 if malformed. */
static long version_major(const char *s, long *minor)
{
    long major = 0;
    const char *p = s;
    if (!(*p >= '0' && *p <= '9')) return -1;
    for (; *p >= '0' && *p <= '9'; p++) major = major < 1000000000L ? 10 * major + (*p - '0') : major;
    if (*p++ != '.' || !(*p >= '0' && *p <= '9')) return -1;
    for (*minor = 0; *p >= '0' && *p <= '9'; p++) *minor = *minor < 1000000000L ? 10 * *minor + (*p - '0') : *minor;
    return *p ? -1 : major;
}

/* format and format_version decide whether the rest can be interpreted: 0 if not. */
static int check_format(hid_t f)
{
    char *fmt = get_str(f, "root", "format", 1), *ver = NULL;
    int ok = 0;
    if (fmt && strcmp(fmt, "dfdcal-h3-table") != 0)
        violation("root attribute format is \"%s\", MUST be \"dfdcal-h3-table\" (not an h3 table)", shown(fmt));
    else if (fmt && (ver = get_str(f, "root", "format_version", 1)) != NULL) {
        long major = version_major(ver, &minor_version);
        if (major < 0)
            violation("root attribute format_version \"%s\" is not MAJOR.MINOR (like %s)", shown(ver), FORMAT_VERSION);
        else if (major > FORMAT_MAJOR)
            violation("format_version %s is newer than this reader (%s; it implements major version %d only): upgrade",
                      shown(ver), FORMAT_VERSION, FORMAT_MAJOR);
        else if (major < FORMAT_MAJOR)
            violation("format_version %s is older than this reader (%s; it implements major version %d only)",
                      shown(ver), FORMAT_VERSION, FORMAT_MAJOR);
        else {
            printf("format_version %s\n", ver);
            ok = 1;
        }
    }
    free(fmt);
    free(ver);
    return ok;
}

/* Section 3; table_id and content_sha256 copied out when well-formed ("" if not). */
static void check_root_attrs(hid_t f, char table_id[65], char content[65])
{
    char *s;
    int v1_1 = minor_version >= 1;   /* 1.1: the two content hashes are required */
    table_id[0] = content[0] = 0;
    need_str(f, "root", "dfdcal_version");
    if ((s = get_str(f, "root", "created_utc", 1)) && !is_utc(s))
        violation("root attribute created_utc \"%s\" is not ISO 8601 UTC (YYYY-MM-DDTHH:MM:SS[.f]Z)", shown(s));
    free(s);
    if ((s = get_str(f, "root", "table_id", 1)) && !is_hex64(s))
        violation("root attribute table_id is not 64 lowercase hex digits");
    else if (s)
        memcpy(table_id, s, 65);
    free(s);
    if ((s = get_str(f, "root", "source_sha256", 1)) && !is_hex64(s))
        violation("root attribute source_sha256 is not 64 lowercase hex digits");
    free(s);
    if ((s = get_str(f, "root", "source_content_sha256", v1_1)) && !is_hex64(s))
        violation("root attribute source_content_sha256 is not 64 lowercase hex digits");
    free(s);
    /* a 1.0 file may carry one: it is then verified too (section 3.1) */
    if ((s = get_str(f, "root", "content_sha256", v1_1)) && !is_hex64(s))
        violation("root attribute content_sha256 is not 64 lowercase hex digits");
    else if (s)
        memcpy(content, s, 65);
    free(s);
}

/* ---- datasets: metadata checked, limits applied, then read -------------------------- */

typedef struct {
    const char *name;
    int f64, rank, required, kernel;   /* kernel: dims 1.. are kernel sizes (<= MAX_KERNEL) */
    hid_t id;
    hsize_t dims[3];
    size_t n;                          /* element count, when the metadata are acceptable */
    void *data;
} dset;

/* Sets d->n, the element count, if the declared shape is within the limits (else reports). */
static int within_limits(dset *d)
{
    int i;
    if (d->dims[0] > MAX_ENTRIES) {
        violation("%s declares %llu entries, more than this reader's limit %d", d->name,
                  (unsigned long long)d->dims[0], MAX_ENTRIES);
        return 0;
    }
    for (i = 1; i < d->rank; i++)
        if (d->dims[i] > MAX_KERNEL) {
            violation("%s declares a kernel size %llu, more than this reader's limit %d", d->name,
                      (unsigned long long)d->dims[i], MAX_KERNEL);
            return 0;
        }
    unsigned long long n = 1, size = d->f64 ? 8 : 4;
    for (i = 0; i < d->rank; i++) n *= d->dims[i];   /* <= 65536 * 1001^2: no overflow */
    if (n > MAX_TOTAL_BYTES / size) {
        violation("%s declares %llu bytes, more than this reader's limit %llu", d->name, n * size, MAX_TOTAL_BYTES);
        return 0;
    }
    d->n = (size_t)n;
    return 1;
}

/* The storage of any dataset before it is read (section 2.2): no external raw data or
 * virtual layout (they read other files), chunks within the limit, and every chunk written:
 * H5Dget_num_chunks equals the product of ceil(dim / chunk dim), so that a corrupted shape
 * is refused from the metadata. 1 if it can be read. */
static int check_layout(hid_t id, hid_t dcpl, const char *name, int rank, const hsize_t *dims, size_t elem)
{
    hsize_t cd[H5S_MAX_RANK], stored = 0;
    unsigned long long chunk = elem, want = 1;
    H5D_layout_t layout = H5Pget_layout(dcpl);
    hid_t sp;
    int i, ok;
    if (H5Pget_external_count(dcpl) != 0) { violation("%s has external storage: refused", name); return 0; }
    if (layout == H5D_CONTIGUOUS || layout == H5D_COMPACT) return 1;
    if (layout != H5D_CHUNKED) { violation("%s has a virtual or unknown layout: refused", name); return 0; }
    if (H5Pget_chunk(dcpl, H5S_MAX_RANK, cd) != rank) { violation("%s: its chunk shape cannot be read", name); return 0; }
    for (i = 0; i < rank && chunk <= MAX_CHUNK_BYTES; i++)   /* each step < 2^53: no overflow */
        chunk *= cd[i] <= MAX_CHUNK_BYTES ? cd[i] : MAX_CHUNK_BYTES + 1;
    if (chunk > MAX_CHUNK_BYTES) {
        violation("%s declares chunks of %llu bytes, more than this reader's limit %llu", name,
                  chunk, MAX_CHUNK_BYTES);
        return 0;
    }
    for (i = 0; i < rank; i++) {             /* saturating: a hostile shape cannot overflow */
        unsigned long long c = cd[i] ? dims[i] / cd[i] + (dims[i] % cd[i] != 0) : 0;
        want = c && want > ~0ull / c ? ~0ull : want * c;
    }
    sp = H5Dget_space(id);
    ok = sp >= 0 && H5Dget_num_chunks(id, sp, &stored) >= 0;
    if (sp >= 0) H5Sclose(sp);
    if (!ok) { violation("%s: its chunk index cannot be read (corrupted file)", name); return 0; }
    if (stored != want) {
        violation("%s declares %llu chunks but stores %llu: every chunk MUST be written (corrupted metadata)",
                  name, want, (unsigned long long)stored);
        return 0;
    }
    return 1;
}

static void check_storage(dset *d, hid_t dcpl)
{
    int i, nf, shuffle = 0, deflate = 0, fletcher = 0;
    if (H5Pget_layout(dcpl) != H5D_CHUNKED) {
        violation("%s MUST be stored chunked", d->name);
        return;
    }
    if (!check_layout(d->id, dcpl, d->name, d->rank, d->dims, d->f64 ? 8 : 4)) return;
    nf = H5Pget_nfilters(dcpl);
    for (i = 0; i < nf; i++) {
        unsigned flags, cdv[8];
        size_t ncd = 8;
        H5Z_filter_t id = H5Pget_filter2(dcpl, (unsigned)i, &flags, &ncd, cdv, 0, NULL, NULL);
        shuffle |= id == H5Z_FILTER_SHUFFLE;
        deflate |= id == H5Z_FILTER_DEFLATE;
        fletcher |= id == H5Z_FILTER_FLETCHER32;
    }
    /* Like dfdcal's validator, other (built-in) filters are tolerated; plugins never load. */
    if (nf < 0 || !(shuffle && deflate && fletcher))
        violation("%s MUST be stored with the filters shuffle + gzip + fletcher32", d->name);
}

/* Opens d->name and checks its type, rank, limits and storage; 1 if it can be read. */
static int inspect(hid_t file, dset *d)
{
    int before = violations, r;
    hid_t ft, sp, dcpl;
    d->id = open_known(file, d->name, H5I_DATASET);
    if (d->id == 0 && d->required) violation("required dataset %s is missing", d->name);
    if (d->id <= 0) return 0;
    if ((ft = H5Dget_type(d->id)) < 0) { violation("%s: its type cannot be read", d->name); return 0; }
    if (H5Tequal(ft, d->f64 ? H5T_IEEE_F64LE : H5T_IEEE_F32LE) <= 0) {
        int be = H5Tget_class(ft) == H5T_FLOAT && H5Tget_order(ft) == H5T_ORDER_BE;
        violation("%s MUST be %s IEEE-754 little-endian%s", d->name, d->f64 ? "float64" : "float32",
                  be ? " (it is big-endian)" : "");
    }
    H5Tclose(ft);
    if ((sp = H5Dget_space(d->id)) < 0) { violation("%s: its shape cannot be read", d->name); return 0; }
    r = H5Sget_simple_extent_type(sp) == H5S_SIMPLE ? H5Sget_simple_extent_ndims(sp) : -1;
    if (r != d->rank) violation("%s has rank %d, MUST have rank %d", d->name, r, d->rank);
    else if (H5Sget_simple_extent_dims(sp, d->dims, NULL) != r) violation("%s: its shape cannot be read", d->name);
    H5Sclose(sp);
    if (violations == before && !within_limits(d)) return 0;
    if ((dcpl = H5Dget_create_plist(d->id)) < 0) { violation("%s: its storage cannot be read", d->name); return 0; }
    check_storage(d, dcpl);
    H5Pclose(dcpl);
    return violations == before;
}

/* Reads an inspected dataset fully, so that HDF5 verifies every chunk's Fletcher-32. */
static void read_all(dset *d)
{
    d->data = malloc(d->n ? d->n * (d->f64 ? 8 : 4) : 1);
    if (!d->data) { violation("%s: out of memory", d->name); return; }
    if (H5Dread(d->id, d->f64 ? H5T_NATIVE_DOUBLE : H5T_NATIVE_FLOAT, H5S_ALL, H5S_ALL, H5P_DEFAULT, d->data) < 0) {
        violation("%s cannot be read: Fletcher-32 checksum or filter failure (corrupted file)", d->name);
        free(d->data);
        d->data = NULL;
    }
}

/* ---- content checks (sections 4 and 8) --------------------------------------------- */

static int all_finite(const dset *d)
{
    size_t i;
    for (i = 0; i < d->n; i++) {
        double v = d->f64 ? ((const double *)d->data)[i] : ((const float *)d->data)[i];
        if (!isfinite(v)) { violation("%s contains NaN or infinite values", d->name); return 0; }
    }
    return 1;
}

/* Each of the dims[0] kernels sums to 1 within SUM_TOLERANCE (accumulated in float64). */
static void check_sums(const dset *d, int print)
{
    size_t e, i, count = d->n / (d->dims[0] ? d->dims[0] : 1), bad = 0;
    const float *h = d->data;
    for (e = 0; e < d->dims[0]; e++) {
        double s = 0;
        for (i = 0; i < count; i++) s += h[e * count + i];
        if (print) printf("  %s[%zu] sum = %.7f\n", d->name + 1, e, s);
        if (!(fabs(s - 1.0) <= SUM_TOLERANCE) && bad++ == 0)
            violation("%s entry %zu sums to %.7f, MUST be 1 (+-%g)", d->name, e, s, SUM_TOLERANCE);
    }
}

static void check_nonnegative(const dset *d)
{
    size_t i;
    for (i = 0; i < d->n; i++) {
        double v = d->f64 ? ((const double *)d->data)[i] : ((const float *)d->data)[i];
        if (v < 0) { violation("%s MUST be >= 0", d->name); return; }
    }
}

enum { DEPTH, H3, PROFILE, H1, H2, RES, RESP, SIGMA, NDSET };

/* Returns K if /depth_m is usable, else 0. */
static size_t check_depth(const dset *d)
{
    size_t i, K = d->dims[0];
    const double *v = d->data;
    if (K < 2) { violation("/depth_m MUST have K >= 2 entries (it has %zu)", K); return 0; }
    for (i = 0; i < K; i++)
        if (!isfinite(v[i]) || !(v[i] > 0)) { violation("/depth_m MUST be finite and positive"); return 0; }
    for (i = 1; i < K; i++)
        if (!(v[i] > v[i - 1])) { violation("/depth_m MUST be strictly increasing"); return 0; }
    return K;
}

/* Shapes (sections 4 and 8.6-8.8) and values of everything read; returns k (0: unusable). */
static size_t check_datasets(dset *ds)
{
    size_t K = ds[DEPTH].data ? check_depth(&ds[DEPTH]) : 0, k = 0, m = 0;
    int i;
    for (i = H3; i < NDSET; i++) {
        dset *d = &ds[i];
        if (!d->data) continue;
        if (K && d->dims[0] != K) {
            violation("%s first dimension is %llu, MUST equal K = %zu", d->name, (unsigned long long)d->dims[0], K);
            continue;
        }
        if (d->rank == 3 && (d->dims[1] != d->dims[2] || d->dims[1] % 2 == 0)) {
            violation("%s kernels are %llu x %llu, MUST be square with odd size", d->name,
                      (unsigned long long)d->dims[1], (unsigned long long)d->dims[2]);
            continue;
        }
        if (!all_finite(d)) continue;
        if (i == H3) {
            k = (size_t)d->dims[1];
            printf("K = %zu entries, h3 k = %zu\n", K, k);
        }
        if (i == PROFILE && (!k || d->dims[1] != k)) {
            violation("/h3_profile MUST be [K, k] with k the /h3 kernel size");
            continue;
        }
        if (i <= H2) check_sums(d, i == H3);
        else check_nonnegative(d);
    }
    if (ds[H1].data && ds[H2].data) {
        if (ds[H1].dims[1] != ds[H2].dims[1] || ds[H1].dims[2] != ds[H2].dims[2] || ds[H1].dims[0] != ds[H2].dims[0])
            violation("/h1 and /h2 MUST have the same shape");
        else if ((m = (size_t)ds[H1].dims[1]) % 2)
            printf("h1/h2 m = %zu\n", m);
    }
    return k;
}

/* ---- groups (section 7) ------------------------------------------------------------ */

static hid_t open_group(hid_t f, const char *name)
{
    hid_t g = open_known(f, name, H5I_GROUP);
    if (g == 0) violation("required group %s is missing", name);
    return g;
}

static void check_camera(hid_t f)
{
    static const char *names[5] = {"focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_number_1", "f_number_2"};
    double v[5];
    int i, ok = 1;
    hid_t g = open_group(f, "/camera");
    if (g <= 0) return;
    for (i = 0; i < 5; i++) {
        if (!get_num(g, "/camera", names[i], &v[i])) ok = 0;
        else if (!(isfinite(v[i]) && v[i] > 0)) { violation("/camera attribute %s MUST be finite and > 0", names[i]); ok = 0; }
    }
    if (ok && !(v[3] > v[4]))
        violation("/camera f_number_1 (image 1, the smaller aperture) MUST exceed f_number_2");
    if (ok)
        printf("camera: F = %g m, focus %g m, pitch %g m, f/%g (image 1), f/%g (image 2)\n",
               v[0], v[1], v[2], v[3], v[4]);
    H5Gclose(g);
}

static void check_regularization(hid_t f, size_t k)
{
    static const char *lambdas[2] = {"lambda_smooth", "lambda_tail"};
    double v;
    int i;
    hid_t g = open_group(f, "/regularization");
    if (g <= 0) return;
    for (i = 0; i < 2; i++)
        if (get_num(g, "/regularization", lambdas[i], &v) && !(isfinite(v) && v >= 0))
            violation("/regularization attribute %s MUST be finite and >= 0", lambdas[i]);
    need_str(g, "/regularization", "smooth_operator");
    need_str(g, "/regularization", "tail_operator");
    if (get_num(g, "/regularization", "kernel_size", &v) && k && !(v == (double)k))
        violation("/regularization kernel_size %g MUST equal the /h3 kernel size %zu", v, k);
    H5Gclose(g);
}

static void check_provenance(hid_t f)
{
    hid_t g = open_group(f, "/provenance");
    if (g <= 0) return;
    need_str(g, "/provenance", "family");
    need_str(g, "/provenance", "command_line");
    need_str(g, "/provenance", "parameters");
    H5Gclose(g);
}


static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* linear, srgb or gamma:<g>, g = digits[.[digits]][(e|E)[+-]digits] (section 7). */
static int is_response(const char *s)
{
    if (strcmp(s, "linear") == 0 || strcmp(s, "srgb") == 0) return 1;
    if (strncmp(s, "gamma:", 6) != 0 || !is_digit(s[6])) return 0;
    for (s += 6; is_digit(*s); s++) {}
    if (*s == '.') for (s++; is_digit(*s); s++) {}
    if (*s == 'e' || *s == 'E') {
        s += s[1] == '+' || s[1] == '-' ? 2 : 1;
        if (!is_digit(*s)) return 0;
        for (; is_digit(*s); s++) {}
    }
    return *s == 0;
}

/* The optional /capture group (format 1.1, section 7). */
static void check_capture(hid_t f)
{
    double black, white, w, h;
    char *s;
    htri_t has_w, has_h;
    hid_t g = open_known(f, "/capture", H5I_GROUP);
    if (g <= 0) return;
    if ((s = get_str(g, "/capture", "response", 1)) && !is_response(s))
        violation("/capture attribute response \"%s\" MUST be linear, srgb or gamma:<g>", shown(s));
    free(s);
    if (get_num(g, "/capture", "black_level", &black) + get_num(g, "/capture", "white_level", &white) == 2 &&
        !(isfinite(black) && isfinite(white) && black < white))
        violation("/capture black_level and white_level MUST be finite with black_level < white_level");
    free(get_str(g, "/capture", "channel", 0));
    has_w = H5Aexists(g, "image_width_px");
    has_h = H5Aexists(g, "image_height_px");
    if ((has_w > 0) != (has_h > 0))
        violation("/capture attributes image_width_px and image_height_px MUST be present together");
    else if (has_w != 0 &&
             get_number(g, "/capture", "image_width_px", &w, 1) + get_number(g, "/capture", "image_height_px", &h, 1) == 2 &&
             !(w > 0 && h > 0))
        violation("/capture image_width_px and image_height_px MUST be positive integers");
    H5Gclose(g);
}

/* ---- content hash (section 5.1) ------------------------------------------------------ */

static void sha256_u64(sha256_ctx *c, uint64_t v)
{
    unsigned char b[8];
    int i;
    for (i = 0; i < 8; i++) b[i] = (unsigned char)(v >> (8 * i));
    sha256_update(c, b, 8);
}

/* str(b) = u64(len) || b */
static void sha256_str(sha256_ctx *c, const char *s, size_t n)
{
    sha256_u64(c, n);
    sha256_update(c, s, n);
}

typedef struct {
    sha256_ctx sha;
    long objects;                   /* visited so far (each path once) */
    unsigned long long bytes;       /* of the datasets hashed so far */
    int failed;                     /* a violation was reported: stop */
} walk_t;

/* A growing list of names (attributes of an object, links of a group). */
typedef struct { char **v; size_t n, cap; const char *refused; int full; } names_t;

static int names_add(names_t *l, const char *name)
{
    if (l->n >= MAX_ATTRS) { l->full = 1; return -1; }
    if (l->n == l->cap) {
        size_t cap = l->cap ? 2 * l->cap : 16;
        char **v = realloc(l->v, cap * sizeof *v);
        if (!v) { l->full = 1; return -1; }
        l->v = v;
        l->cap = cap;
    }
    if (!(l->v[l->n] = strdup(name))) { l->full = 1; return -1; }
    l->n++;
    return 0;
}

static void names_free(names_t *l)
{
    size_t i;
    for (i = 0; i < l->n; i++) free(l->v[i]);
    free(l->v);
}

/* strcmp compares as unsigned char: the UTF-8 byte order section 5.1 sorts by. */
static int by_bytes(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

static herr_t attr_name(hid_t loc, const char *name, const H5A_info_t *info, void *data)
{
    (void)loc;
    (void)info;
    return names_add(data, name) < 0 ? 1 : 0;
}

static herr_t link_name(hid_t loc, const char *name, const H5L_info_t *info, void *data)
{
    names_t *l = data;
    (void)loc;
    /* a name with '/' (only corrupted metadata has one) would be opened as a path */
    if (info->type != H5L_TYPE_HARD || strchr(name, '/') || strcmp(name, ".") == 0) {
        l->refused = info->type == H5L_TYPE_SOFT ? "soft" : info->type == H5L_TYPE_EXTERNAL ? "external"
                     : info->type == H5L_TYPE_HARD ? "malformed" : "user-defined";
        names_add(l, name);      /* the last name is the refused link's */
        return 1;
    }
    return names_add(l, name) < 0 ? 1 : 0;
}

static void swap_bytes(unsigned char *p, size_t n, size_t size)
{
    size_t i, j;
    for (i = 0; i < n; i++, p += size)
        for (j = 0; j < size / 2; j++) {
            unsigned char t = p[j];
            p[j] = p[size - 1 - j];
            p[size - 1 - j] = t;
        }
}

static herr_t read_value(hid_t obj, int dataset, hid_t mem, void *buf)
{
    return dataset ? H5Dread(obj, mem, H5S_ALL, H5S_ALL, H5P_DEFAULT, buf) : H5Aread(obj, mem, buf);
}

/* The elements of a string value: str(utf8) each, fixed-length trailing NULs removed. */
static int hash_strings(walk_t *w, hid_t obj, int dataset, hid_t ft, size_t n, const char *what)
{
    htri_t vl = H5Tis_variable_str(ft);
    size_t i, size = H5Tget_size(ft);
    int ok = 0;
    if (vl > 0) {
        char **v = calloc(n ? n : 1, sizeof *v);
        hid_t mt = H5Tcopy(H5T_C_S1);
        if (v && mt >= 0 && H5Tset_size(mt, H5T_VARIABLE) >= 0 && H5Tset_cset(mt, H5Tget_cset(ft)) >= 0 &&
            read_value(obj, dataset, mt, v) >= 0) {
            for (i = 0; i < n; i++) sha256_str(&w->sha, v[i] ? v[i] : "", v[i] ? strlen(v[i]) : 0);
            ok = 1;
        }
        if (v) for (i = 0; i < n; i++) if (v[i]) H5free_memory(v[i]);
        free(v);
        if (mt >= 0) H5Tclose(mt);
    } else if (vl == 0 && size > 0) {
        char *b = malloc(n * size > 0 ? n * size : 1);
        if (b && read_value(obj, dataset, ft, b) >= 0) {
            for (i = 0; i < n; i++) {
                size_t len = size;
                while (len > 0 && b[i * size + len - 1] == 0) len--;
                sha256_str(&w->sha, b + i * size, len);
            }
            ok = 1;
        }
        free(b);
    }
    if (!ok) violation("%s cannot be read (corrupted file or out of memory)", what);
    return ok;
}

/* value(...) of section 5.1 into the hash: tag, size, u64 rank, u64 dims, elements. The
 * shape, type and (for a dataset) storage are checked before anything is read. */
static int hash_value(walk_t *w, hid_t obj, int dataset, const char *what)
{
    hid_t ft = dataset ? H5Dget_type(obj) : H5Aget_type(obj);
    hid_t sp = dataset ? H5Dget_space(obj) : H5Aget_space(obj), base = -1, dcpl = -1;
    hsize_t dims[H5S_MAX_RANK];
    unsigned long long n = 1, limit = dataset ? MAX_TOTAL_BYTES - w->bytes : MAX_ATTR_BYTES;
    H5S_class_t sc = sp < 0 ? H5S_NO_CLASS : H5Sget_simple_extent_type(sp);
    H5T_class_t cl = ft < 0 ? H5T_NO_CLASS : H5Tget_class(ft);
    size_t size = 0, elem;
    unsigned char tag = 0, *buf = NULL;
    int rank = sc == H5S_SCALAR ? 0 : sc == H5S_SIMPLE ? H5Sget_simple_extent_dims(sp, dims, NULL) : -1, i, ok = 0;
    H5T_order_t order = H5T_ORDER_ERROR;

    if (ft < 0 || sp < 0 || rank < 0) {
        violation("%s has an empty or unreadable shape or type: it cannot be hashed", what);
        goto done;
    }
    for (i = 0; i < rank; i++) n = dims[i] && n > ~0ull / dims[i] ? ~0ull : n * dims[i];
    if (cl == H5T_FLOAT || cl == H5T_INTEGER || cl == H5T_ENUM) {
        base = cl == H5T_ENUM ? H5Tget_super(ft) : H5Tcopy(ft);
        size = base < 0 ? 0 : H5Tget_size(base);
        order = base < 0 ? H5T_ORDER_ERROR : H5Tget_order(base);
        tag = cl == H5T_FLOAT ? 'f' : base >= 0 && H5Tget_sign(base) == H5T_SGN_NONE ? 'u' : 'i';
        if ((base >= 0 && H5Tget_class(base) != (cl == H5T_FLOAT ? H5T_FLOAT : H5T_INTEGER)) ||
            !(size == 1 || size == 2 || size == 4 || size == 8) || (cl == H5T_FLOAT && size == 1) ||
            !(order == H5T_ORDER_LE || order == H5T_ORDER_BE || (order == H5T_ORDER_NONE && size == 1))) {
            violation("%s is a number of %zu bytes the content hash does not define: refused", what, size);
            goto done;
        }
    } else if (cl == H5T_STRING) {
        tag = 's';
    } else {
        violation("%s has an HDF5 type (class %d) that is not a float, integer, enum or string: "
                  "it cannot be hashed, refused", what, (int)cl);
        goto done;
    }
    elem = tag == 's' ? (H5Tis_variable_str(ft) > 0 ? sizeof(char *) : H5Tget_size(ft)) : size;
    if (!elem || n > limit / elem) {
        violation("%s declares %llu elements of %zu bytes, beyond this reader's limits", what, n, elem);
        goto done;
    }
    if (dataset) {
        if ((dcpl = H5Dget_create_plist(obj)) < 0) { violation("%s: its storage cannot be read", what); goto done; }
        if (!check_layout(obj, dcpl, what, rank, dims, elem)) goto done;
        w->bytes += n * elem;
    }
    sha256_update(&w->sha, &tag, 1);
    {
        unsigned char sz = (unsigned char)size;
        sha256_update(&w->sha, &sz, 1);
    }
    sha256_u64(&w->sha, (uint64_t)rank);
    for (i = 0; i < rank; i++) sha256_u64(&w->sha, dims[i]);
    if (tag == 's') {
        ok = hash_strings(w, obj, dataset, ft, (size_t)n, what);
        goto done;
    }
    /* read in the stored type itself (no conversion: the stored bits), then made LE */
    if (!(buf = malloc(n * size > 0 ? n * size : 1)) || read_value(obj, dataset, ft, buf) < 0) {
        violation("%s cannot be read: Fletcher-32 checksum or filter failure (corrupted file)", what);
        goto done;
    }
    if (order == H5T_ORDER_BE) swap_bytes(buf, (size_t)n, size);
    sha256_update(&w->sha, buf, (size_t)(n * size));
    ok = 1;
done:
    free(buf);
    if (dcpl >= 0) H5Pclose(dcpl);
    if (base >= 0) H5Tclose(base);
    if (ft >= 0) H5Tclose(ft);
    if (sp >= 0) H5Sclose(sp);
    if (!ok) w->failed = 1;
    return ok;
}

/* Records of one object (section 5.1): G or D, its attributes by name, then its members. */
static void hash_object(walk_t *w, hid_t obj, const char *path, int depth)
{
    names_t attrs = {NULL, 0, 0, NULL, 0}, links = {NULL, 0, 0, NULL, 0};
    H5I_type_t type = H5Iget_type(obj);
    hsize_t idx = 0;
    size_t i, plen = strlen(path);
    int root = strcmp(path, "/") == 0;
    if (++w->objects > MAX_OBJECTS || depth > MAX_DEPTH) {
        violation("%s: more than %d objects or %d nested groups (hard-link cycle?): refused",
                  shown(path), MAX_OBJECTS, MAX_DEPTH);
        w->failed = 1;
        return;
    }
    if (type != H5I_GROUP && type != H5I_DATASET) {
        violation("%s is neither a group nor a dataset (a named datatype?): it cannot be hashed", shown(path));
        w->failed = 1;
        return;
    }
    sha256_update(&w->sha, type == H5I_GROUP ? "G" : "D", 1);
    sha256_str(&w->sha, path, plen);
    if (type == H5I_DATASET && !hash_value(w, obj, 1, shown(path))) return;
    if (H5Aiterate2(obj, H5_INDEX_NAME, H5_ITER_INC, &idx, attr_name, &attrs) != 0 || attrs.full) {
        violation("%s: its attributes cannot be listed (corrupted, or more than %d)", shown(path), MAX_ATTRS);
        w->failed = 1;
    }
    if (attrs.n) qsort(attrs.v, attrs.n, sizeof *attrs.v, by_bytes);
    for (i = 0; i < attrs.n && !w->failed; i++) {
        hid_t a;
        if (root && (strcmp(attrs.v[i], "content_sha256") == 0 || strcmp(attrs.v[i], "created_utc") == 0)) continue;
        if ((a = H5Aopen(obj, attrs.v[i], H5P_DEFAULT)) < 0) {
            violation("%s attribute %s cannot be opened (corrupted file)", shown(path), shown(attrs.v[i]));
            w->failed = 1;
            break;
        }
        sha256_update(&w->sha, "A", 1);
        sha256_str(&w->sha, path, plen);
        sha256_str(&w->sha, attrs.v[i], strlen(attrs.v[i]));
        {
            char what[300];
            snprintf(what, sizeof what, "%s attribute %s", shown(path), shown(attrs.v[i]));
            hash_value(w, a, 0, what);
        }
        H5Aclose(a);
    }
    names_free(&attrs);
    if (type != H5I_GROUP || w->failed) return;
    idx = 0;
    if (H5Literate(obj, H5_INDEX_NAME, H5_ITER_INC, &idx, link_name, &links) < 0 || links.full) {
        violation("%s: its members cannot be listed (corrupted, or more than %d)", shown(path), MAX_ATTRS);
        w->failed = 1;
    } else if (links.refused) {
        violation("%s%s%s is a %s link: the format has only hard links (section 5.1), refused", root ? "" : shown(path),
                  "/", shown(links.v[links.n - 1]), links.refused);
        w->failed = 1;
    }
    if (links.n) qsort(links.v, links.n, sizeof *links.v, by_bytes);
    for (i = 0; i < links.n && !w->failed; i++) {
        size_t clen = plen + strlen(links.v[i]) + 2;
        char *child = malloc(clen);
        hid_t o;
        if (!child) { violation("out of memory"); w->failed = 1; break; }
        snprintf(child, clen, "%s/%s", root ? "" : path, links.v[i]);
        if ((o = H5Oopen(obj, links.v[i], H5P_DEFAULT)) < 0) {
            violation("%s cannot be opened (corrupted file)", shown(child));
            w->failed = 1;
        } else {
            hash_object(w, o, child, depth + 1);
            H5Oclose(o);
        }
        free(child);
    }
    names_free(&links);
}

/* content_sha256 equals the digest of section 5.1 over the whole file. */
static void verify_content(hid_t f, const char *stored)
{
    walk_t w;
    char digest[65];
    hid_t root = H5Oopen(f, "/", H5P_DEFAULT);
    memset(&w, 0, sizeof w);
    sha256_init(&w.sha);
    if (root < 0) { violation("the root group cannot be opened (corrupted file)"); return; }
    hash_object(&w, root, "/", 0);
    H5Oclose(root);
    if (w.failed) return;
    sha256_hex(&w.sha, digest);
    if (strcmp(stored, digest) != 0)
        violation("content_sha256 does not match the content hash of section 5.1 (%s): changed or corrupted after writing", digest);
    else
        printf("content_sha256 %s (verified)\n", digest);
}

/* ---- main -------------------------------------------------------------------------- */

static void verify_table_id(dset *ds, const char *stored)
{
    char id[65];
    sha256_ctx c;
    sha256_init(&c);
    sha256_f64le(&c, ds[DEPTH].data, ds[DEPTH].n);
    sha256_f32le(&c, ds[H3].data, ds[H3].n);
    sha256_f32le(&c, ds[H1].data, ds[H1].n);
    sha256_f32le(&c, ds[H2].data, ds[H2].n);
    sha256_hex(&c, id);
    if (strcmp(stored, id) != 0) violation("table_id does not match the sha256 of the data (%s)", id);
    else printf("table_id %s (verified)\n", id);
}

static int finish(void)
{
    if (violations) { printf("INVALID: %d violation(s)\n", violations); return 1; }
    printf("VALID\n");
    return 0;
}

/* The whole check of one file; the exit code. */
static int check_file(const char *path)
{
    dset ds[NDSET] = {
        {"/depth_m", 1, 1, 1, 0, 0, {0}, 0, NULL}, {"/h3", 0, 3, 1, 1, 0, {0}, 0, NULL},
        {"/h3_profile", 0, 2, 1, 1, 0, {0}, 0, NULL}, {"/h1", 0, 3, 1, 1, 0, {0}, 0, NULL},
        {"/h2", 0, 3, 1, 1, 0, {0}, 0, NULL}, {"/residual", 0, 1, 1, 0, 0, {0}, 0, NULL},
        {"/residual_profile", 0, 1, 1, 0, 0, {0}, 0, NULL}, {"/depth_sigma_m", 1, 1, 0, 0, 0, {0}, 0, NULL}};
    char table_id[65], content[65];
    struct stat st;
    unsigned long long total = 0;
    int i, ok[NDSET];

    if (stat(path, &st) != 0 || !S_ISREG(st.st_mode)) {
        violation("%s is not a regular file", shown(path));
        return finish();
    }
    /* HDF5 errors are reported by us, one line each; a filter is never loaded as a plugin */
    if (H5Eset_auto2(H5E_DEFAULT, NULL, NULL) < 0 || H5PLset_loading_state(0) < 0) {
        violation("libhdf5 cannot be configured");
        return finish();
    }
    hid_t f = H5Fopen(path, H5F_ACC_RDONLY, H5P_DEFAULT);
    if (f < 0) { violation("%s cannot be opened as HDF5", shown(path)); return finish(); }
    if (!check_format(f)) { H5Fclose(f); return finish(); }
    check_root_attrs(f, table_id, content);

    for (i = 0; i < NDSET; i++) {
        ok[i] = inspect(f, &ds[i]);
        if (ok[i]) total += (unsigned long long)ds[i].n * (ds[i].f64 ? 8 : 4);
    }
    if (total > MAX_TOTAL_BYTES)
        violation("the datasets declare %llu bytes in all, more than this reader's limit %llu", total, MAX_TOTAL_BYTES);
    else
        for (i = 0; i < NDSET; i++) if (ok[i]) read_all(&ds[i]);

    size_t k = check_datasets(ds);
    check_camera(f);
    check_regularization(f, k);
    check_provenance(f);
    check_capture(f);
    if (violations == 0) {
        verify_table_id(ds, table_id);
        printf("depth %.4f .. %.4f m\n", ((double *)ds[DEPTH].data)[0], ((double *)ds[DEPTH].data)[ds[DEPTH].n - 1]);
    }
    for (i = 0; i < NDSET; i++) {
        free(ds[i].data);
        if (ds[i].id > 0) H5Dclose(ds[i].id);
    }
    /* last, with the datasets above freed: it reads every dataset once more, one at a time */
    if (violations == 0 && content[0]) verify_content(f, content);
    H5Fclose(f);
    return finish();
}

#if defined(__SANITIZE_ADDRESS__)            /* gcc */
#define UNDER_ASAN 1
#elif defined(__has_feature)                  /* clang */
#if __has_feature(address_sanitizer)
#define UNDER_ASAN 1
#endif
#endif

/* libhdf5 trusts sizes in corrupted metadata (one bit flip makes it allocate 8 GB): the
 * check's address space is capped, so that such an allocation fails inside libhdf5, which
 * then reports an error. (AddressSanitizer needs terabytes of address space: under it, use
 * ASAN_OPTIONS=allocator_may_return_null=1:max_allocation_size_mb=2048 instead.) */
static void limit_memory(void)
{
#if !defined(UNDER_ASAN)
    struct rlimit rl;
    if (getrlimit(RLIMIT_AS, &rl) == 0 && (rl.rlim_cur == RLIM_INFINITY || rl.rlim_cur > MAX_ADDRESS_SPACE)) {
        rl.rlim_cur = MAX_ADDRESS_SPACE;
        setrlimit(RLIMIT_AS, &rl);   /* lowering one's own soft limit needs no privilege */
    }
#endif
}

/* libhdf5 1.10 can fault on some corrupted metadata (README.md): the check runs in a child
 * process, so that a fault or a hang there is refused with one line, not a crash. */
static int isolated(const char *path)
{
    struct timespec tick = {0, 10 * 1000 * 1000};
    long waited = 0;
    int st;
    pid_t pid, r;
    fflush(stdout);
    if ((pid = fork()) < 0) { limit_memory(); return check_file(path); }   /* in-process */
    if (pid == 0) { limit_memory(); exit(check_file(path)); }
    while ((r = waitpid(pid, &st, WNOHANG)) == 0 || (r < 0 && errno == EINTR)) {
        if (waited++ >= 100L * MAX_SECONDS) {
            kill(pid, SIGKILL);
            waitpid(pid, &st, 0);
            violation("%s: the check took more than %d s: refused", shown(path), MAX_SECONDS);
            return finish();
        }
        nanosleep(&tick, NULL);
    }
    if (r < 0) { violation("%s: the check process was lost", shown(path)); return finish(); }
    if (WIFEXITED(st)) return WEXITSTATUS(st);
    violation("%s: libhdf5 crashed (signal %d) reading it: corrupted file, refused", shown(path),
              WIFSIGNALED(st) ? WTERMSIG(st) : 0);
    return finish();
}

/* `--sha256 FILE`: the SHA-256 of a file's bytes, as sha256sum prints it. */
static int file_sha256(const char *path)
{
    static unsigned char buf[1 << 16];
    char hex[65];
    size_t n;
    sha256_ctx c;
    FILE *fp = fopen(path, "rb");
    if (!fp) { fprintf(stderr, "%s: cannot be opened: %s\n", shown(path), strerror(errno)); return 2; }
    sha256_init(&c);
    while ((n = fread(buf, 1, sizeof buf, fp)) > 0) sha256_update(&c, buf, n);
    if (ferror(fp)) { fprintf(stderr, "%s: cannot be read\n", shown(path)); fclose(fp); return 2; }
    fclose(fp);
    sha256_hex(&c, hex);
    printf("%s  %s\n", hex, path);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 3 && strcmp(argv[1], "--sha256") == 0) return file_sha256(argv[2]);
    if (argc != 2) { fprintf(stderr, "usage: %s TABLE.h5 | --sha256 FILE\n", argv[0]); return 2; }
    return isolated(argv[1]);
}
