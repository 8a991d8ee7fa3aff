/*
 * h3table_check: load a dfdcal h3 table (docs/table-format.md, format 1.x) with libhdf5
 * alone, check the spec's MUSTs, and print the kernel sums.
 *
 *   h3table_check TABLE.h5        exit 0: valid; exit 1: violations (listed); exit 2: usage
 *
 * It is deliberately independent of dfdcal: everything it knows comes from the spec.
 * Build: `make` (uses h5cc) or `cc h3table_check.c -lhdf5`.
 */
#include <hdf5.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int violations = 0;

static void violation(const char *fmt, const char *a)
{
    printf("VIOLATION: ");
    printf(fmt, a);
    printf("\n");
    violations++;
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
    while (len--) {
        c->buf[c->n++] = *p++;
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
    for (i = 0; i < 8; i++) sprintf(out + 8 * i, "%08x", c->h[i]);
    out[64] = 0;
}

/* ---- HDF5 helpers ------------------------------------------------------------------ */

/* A string attribute (variable or fixed length) into buf; 0 if missing. */
static int read_str_attr(hid_t obj, const char *name, char *buf, size_t size)
{
    if (H5Aexists(obj, name) <= 0) return 0;
    hid_t a = H5Aopen(obj, name, H5P_DEFAULT), ft = H5Aget_type(a);
    int ok = 0;
    buf[0] = 0;
    if (H5Tget_class(ft) == H5T_STRING) {
        if (H5Tis_variable_str(ft) > 0) {
            char *s = NULL;
            hid_t mt = H5Tcopy(H5T_C_S1);
            H5Tset_size(mt, H5T_VARIABLE);
            H5Tset_cset(mt, H5Tget_cset(ft));
            if (H5Aread(a, mt, &s) >= 0 && s) {
                snprintf(buf, size, "%s", s);
                H5free_memory(s);
                ok = 1;
            }
            H5Tclose(mt);
        } else {
            size_t n = H5Tget_size(ft);
            char *tmp = calloc(n + 1, 1);
            hid_t mt = H5Tcopy(ft);
            if (H5Aread(a, mt, tmp) >= 0) { snprintf(buf, size, "%s", tmp); ok = 1; }
            H5Tclose(mt);
            free(tmp);
        }
    }
    H5Tclose(ft);
    H5Aclose(a);
    return ok;
}

static int read_num_attr(hid_t obj, const char *name, double *v)
{
    if (H5Aexists(obj, name) <= 0) return 0;
    hid_t a = H5Aopen(obj, name, H5P_DEFAULT), ft = H5Aget_type(a);
    int ok = 0;
    H5T_class_t cl = H5Tget_class(ft);
    if (cl == H5T_FLOAT || cl == H5T_INTEGER) ok = H5Aread(a, H5T_NATIVE_DOUBLE, v) >= 0;
    H5Tclose(ft);
    H5Aclose(a);
    return ok;
}

/* Reads dataset `name` as little-endian float64 (f64=1) or float32 into a new buffer.
 * Checks the stored type class/size, rank and filters; a failed read (Fletcher-32) is a
 * violation. Returns the element count, dims in dims[]. */
static size_t read_dataset(hid_t file, const char *name, int f64, int rank, hsize_t dims[3], void **out)
{
    char msg[256];
    *out = NULL;
    if (H5Lexists(file, name, H5P_DEFAULT) <= 0) { violation("required dataset %s is missing", name); return 0; }
    hid_t d = H5Dopen(file, name, H5P_DEFAULT), ft = H5Dget_type(d), sp = H5Dget_space(d);
    size_t n = 1;
    int r = H5Sget_simple_extent_ndims(sp), i;
    if (H5Tget_class(ft) != H5T_FLOAT || H5Tget_size(ft) != (size_t)(f64 ? 8 : 4)) {
        snprintf(msg, sizeof msg, "%s MUST be %s", name, f64 ? "float64" : "float32");
        violation("%s", msg);
    }
    if (r != rank) {
        snprintf(msg, sizeof msg, "%s has rank %d, MUST have %d", name, r, rank);
        violation("%s", msg);
        n = 0;
    } else {
        H5Sget_simple_extent_dims(sp, dims, NULL);
        for (i = 0; i < rank; i++) n *= dims[i];
    }
    hid_t pl = H5Dget_create_plist(d);
    int nf = H5Pget_nfilters(pl), deflate = 0, shuffle = 0, fletcher = 0;
    for (i = 0; i < nf; i++) {
        unsigned flags, cd[8];
        size_t ncd = 8;
        H5Z_filter_t fid = H5Pget_filter2(pl, (unsigned)i, &flags, &ncd, cd, 0, NULL, NULL);
        deflate |= fid == H5Z_FILTER_DEFLATE;
        shuffle |= fid == H5Z_FILTER_SHUFFLE;
        fletcher |= fid == H5Z_FILTER_FLETCHER32;
    }
    if (!(deflate && shuffle && fletcher)) violation("%s MUST use gzip + shuffle + fletcher32 filters", name);
    H5Pclose(pl);
    if (n > 0) {
        *out = malloc(n * (f64 ? 8 : 4));
        if (H5Dread(d, f64 ? H5T_IEEE_F64LE : H5T_IEEE_F32LE, H5S_ALL, H5S_ALL, H5P_DEFAULT, *out) < 0) {
            violation("%s cannot be read: Fletcher-32 checksum or filter failure (corrupted file)", name);
            free(*out);
            *out = NULL;
            n = 0;
        }
    }
    H5Sclose(sp);
    H5Tclose(ft);
    H5Dclose(d);
    return n;
}

/* Each of the K kernels of `count` values sums to 1 within 1e-4; prints the sums. */
static void check_sums(const char *name, const float *h, size_t K, size_t count, int print)
{
    size_t e, i;
    for (e = 0; e < K; e++) {
        double s = 0;
        for (i = 0; i < count; i++) s += h[e * count + i];
        if (print) printf("  %s[%zu] sum = %.7f\n", name, e, s);
        if (!(fabs(s - 1.0) <= 1e-4)) {
            char msg[128];
            snprintf(msg, sizeof msg, "%s entry %zu sums to %.7f, MUST be 1 (+-1e-4)", name, e, s);
            violation("%s", msg);
        }
    }
}

int main(int argc, char **argv)
{
    char s[512], id[65];
    hsize_t dd[3] = {0}, d3[3] = {0}, d1[3] = {0}, d2[3] = {0}, dp[3] = {0}, dr[3] = {0}, drp[3] = {0};
    double *depth = NULL;
    float *h3 = NULL, *h1 = NULL, *h2 = NULL, *prof = NULL, *res = NULL, *resp = NULL;
    size_t K = 0, k = 0, m = 0, i;

    if (argc != 2) { fprintf(stderr, "usage: %s TABLE.h5\n", argv[0]); return 2; }
    H5Eset_auto(H5E_DEFAULT, NULL, NULL);   /* we report errors ourselves */
    hid_t f = H5Fopen(argv[1], H5F_ACC_RDONLY, H5P_DEFAULT);
    if (f < 0) { printf("VIOLATION: %s cannot be opened as HDF5\n", argv[1]); return 1; }

    if (!read_str_attr(f, "format", s, sizeof s) || strcmp(s, "dfdcal-h3-table") != 0)
        { printf("VIOLATION: root attribute format MUST be \"dfdcal-h3-table\"\n"); return 1; }
    if (!read_str_attr(f, "format_version", s, sizeof s))
        { printf("VIOLATION: root attribute format_version is missing\n"); return 1; }
    if (atoi(s) != 1) {
        printf("VIOLATION: format_version %s: this reader implements major version 1 only; "
               "use a reader for version %d.x\n", s, atoi(s));
        return 1;
    }
    printf("format_version %s\n", s);
    const char *root[] = {"dfdcal_version", "created_utc", "table_id", "source_sha256"};
    for (i = 0; i < 4; i++)
        if (!read_str_attr(f, root[i], s, sizeof s)) violation("root attribute %s is missing", root[i]);

    K = read_dataset(f, "/depth_m", 1, 1, dd, (void **)&depth);
    for (i = 1; i < K; i++)
        if (!(depth[i] > depth[i - 1])) { violation("%s MUST be strictly increasing", "/depth_m"); break; }
    for (i = 0; i < K; i++)
        if (!(depth[i] > 0) || !isfinite(depth[i])) { violation("%s MUST be finite and positive", "/depth_m"); break; }
    if (K && K < 2) violation("%s MUST have K >= 2 entries", "/depth_m");

    size_t n3 = read_dataset(f, "/h3", 0, 3, d3, (void **)&h3);
    size_t n1 = read_dataset(f, "/h1", 0, 3, d1, (void **)&h1);
    size_t n2 = read_dataset(f, "/h2", 0, 3, d2, (void **)&h2);
    size_t np_ = read_dataset(f, "/h3_profile", 0, 2, dp, (void **)&prof);
    size_t nr = read_dataset(f, "/residual", 0, 1, dr, (void **)&res);
    size_t nrp = read_dataset(f, "/residual_profile", 0, 1, drp, (void **)&resp);
    if (n3) {
        k = d3[1];
        if (d3[0] != K) violation("%s first dimension MUST equal K", "/h3");
        if (d3[1] != d3[2] || k % 2 == 0) violation("%s kernels MUST be square with odd size", "/h3");
        else { printf("K = %zu entries, h3 k = %zu\n", K, k); check_sums("h3", h3, K, k * k, 1); }
    }
    if (n1 && n2) {
        m = d1[1];
        if (d1[0] != K || d2[0] != K || d1[1] != d2[1] || d1[2] != d2[2] || d1[1] != d1[2] || m % 2 == 0)
            violation("%s MUST both be [K, m, m] with m odd", "/h1 and /h2");
        else { printf("h1/h2 m = %zu\n", m); check_sums("h1", h1, K, m * m, 0); check_sums("h2", h2, K, m * m, 0); }
    }
    if (np_ && (dp[0] != K || dp[1] != k)) violation("%s MUST be [K, k]", "/h3_profile");
    else if (np_) check_sums("h3_profile", prof, K, k, 0);
    if (nr && dr[0] != K) violation("%s MUST be [K]", "/residual");
    if (nrp && drp[0] != K) violation("%s MUST be [K]", "/residual_profile");
    for (i = 0; i < nr; i++) if (!(res[i] >= 0)) { violation("%s MUST be >= 0", "/residual"); break; }

    const char *cam[] = {"focal_length_m", "focus_distance_m", "pixel_pitch_m", "f_number_1", "f_number_2"};
    double cv[5] = {0};
    if (H5Lexists(f, "/camera", H5P_DEFAULT) <= 0) violation("group %s is missing", "/camera");
    else {
        hid_t g = H5Gopen(f, "/camera", H5P_DEFAULT);
        for (i = 0; i < 5; i++) {
            if (!read_num_attr(g, cam[i], &cv[i])) violation("/camera attribute %s is missing", cam[i]);
            else if (!(cv[i] > 0)) violation("/camera attribute %s MUST be positive", cam[i]);
        }
        if (!(cv[3] > cv[4])) violation("%s", "/camera f_number_1 (image 1, smaller aperture) MUST exceed f_number_2");
        printf("camera: F = %g m, focus %g m, pitch %g m, f/%g (image 1), f/%g (image 2)\n",
               cv[0], cv[1], cv[2], cv[3], cv[4]);
        H5Gclose(g);
    }
    const char *reg[] = {"lambda_smooth", "lambda_tail", "smooth_operator", "tail_operator", "kernel_size"};
    const char *prov[] = {"family", "command_line", "parameters"};
    const char *groups[] = {"/regularization", "/provenance"};
    for (int gi = 0; gi < 2; gi++) {
        if (H5Lexists(f, groups[gi], H5P_DEFAULT) <= 0) { violation("group %s is missing", groups[gi]); continue; }
        hid_t g = H5Gopen(f, groups[gi], H5P_DEFAULT);
        const char **names = gi ? prov : reg;
        for (i = 0; i < (gi ? 3u : 5u); i++)
            if (H5Aexists(g, names[i]) <= 0) violation("attribute %s is missing", names[i]);
        double ks;
        if (!gi && read_num_attr(g, "kernel_size", &ks) && k && (size_t)ks != k)
            violation("%s", "/regularization kernel_size MUST equal the /h3 kernel size");
        H5Gclose(g);
    }

    if (violations == 0) {
        sha256_ctx c;
        sha256_init(&c);
        sha256_update(&c, depth, K * 8);   /* buffers were read as little-endian */
        sha256_update(&c, h3, n3 * 4);
        sha256_update(&c, h1, n1 * 4);
        sha256_update(&c, h2, n2 * 4);
        sha256_hex(&c, id);
        read_str_attr(f, "table_id", s, sizeof s);
        if (strcmp(s, id) != 0) violation("table_id does not match sha256 of the data (%s)", id);
        else printf("table_id %s (verified)\n", id);
        printf("depth %.4f .. %.4f m\n", depth[0], depth[K - 1]);
    }
    free(depth); free(h3); free(h1); free(h2); free(prof); free(res); free(resp);
    H5Fclose(f);
    if (violations) { printf("INVALID: %d violation(s)\n", violations); return 1; }
    printf("VALID\n");
    return 0;
}
