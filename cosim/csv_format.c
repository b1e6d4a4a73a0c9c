/*
 * Rows of doubles as CSV text, each cell the bytes of Python's repr(float).
 *
 * cosim/csv_format.py calls nnhfc_csv_rows once per block of rows (a results
 * CSV's, cosim/results.py's CsvWriter); where no C compiler is present the writer
 * formats with repr itself, to the same bytes.
 *
 * repr(x) of a double (Python's float_repr_style 'short', format code 'r'):
 *   - the shortest decimal digits that read back as x (David Gay's dtoa, mode 0:
 *     among the shortest, the nearest to x; an exact tie, to the even digit).
 *     Ryu's d2d computes the same digits (ryu_d2s.c, vendored);
 *   - with decpt the place of the decimal point (x = 0.d1d2...dn * 10^decpt):
 *     fixed notation for -4 < decpt <= 16 (1e-4 <= |x| < 1e16), "123.45",
 *     "0.00012", and integers with ".0" ("100.0");
 *     else d.ddd, 'e', the exponent's sign and at least two of its digits:
 *     "1e+16", "1.5e-05", "5e-324";
 *   - "nan" (any sign and payload), "inf", "-inf", "0.0", "-0.0".
 * The cells are joined by ',' and each row ends in "\r\n": csv.writer's excel
 * dialect, which never quotes these cells.
 */

#include <stdbool.h>
#include <stdint.h>
#include <string.h>

#include "ryu_d2s.c"

/* The longest cell: "-2.2250738585072014e-308", 24 bytes. A cell writes up to 33 bytes
 * from its start (repr_double's fixed-size copies): the bytes past it are the next cell's,
 * and a buffer has NNHFC_SLACK more at its end. */
#define NNHFC_CELL_MAX 24
#define NNHFC_SLACK 16

/*
 * The decimal digits of v (below 10^17), most significant first, into end[-n] .. end[-1]
 * for n = decimalLength17(v): two at a time from DIGIT_TABLE, the low eight with 32-bit
 * arithmetic, as Ryu's own to_chars writes them (d2s.c, the part of it this file replaces).
 */
static void write_digits(uint64_t v, char *end)
{
    if ((v >> 32) != 0) {                  /* the low eight digits; q < 10^9 */
        const uint64_t q = div1e8(v);
        uint32_t low = (uint32_t)v - 100000000 * (uint32_t)q;
        v = q;
        const uint32_t c = low % 10000;
        low /= 10000;
        const uint32_t d = low % 10000;
        memcpy(end - 2, DIGIT_TABLE + (c % 100) * 2, 2);
        memcpy(end - 4, DIGIT_TABLE + (c / 100) * 2, 2);
        memcpy(end - 6, DIGIT_TABLE + (d % 100) * 2, 2);
        memcpy(end - 8, DIGIT_TABLE + (d / 100) * 2, 2);
        end -= 8;
    }
    uint32_t w = (uint32_t)v;
    while (w >= 10000) {
        const uint32_t c = w % 10000;
        w /= 10000;
        memcpy(end - 2, DIGIT_TABLE + (c % 100) * 2, 2);
        memcpy(end - 4, DIGIT_TABLE + (c / 100) * 2, 2);
        end -= 4;
    }
    if (w >= 100) {
        memcpy(end - 2, DIGIT_TABLE + (w % 100) * 2, 2);
        w /= 100;
        end -= 2;
    }
    if (w >= 10) {
        memcpy(end - 2, DIGIT_TABLE + w * 2, 2);
    } else {
        end[-1] = (char)('0' + w);
    }
}

/* repr(f) into out (at least NNHFC_CELL_MAX bytes); returns the bytes written. */
static int repr_double(const double f, char *const out)
{
    const uint64_t bits = double_to_bits(f);
    const bool sign = (bits >> 63) != 0;
    const uint64_t mantissa = bits & ((1ull << DOUBLE_MANTISSA_BITS) - 1);
    const uint32_t exponent = (uint32_t)((bits >> DOUBLE_MANTISSA_BITS) & 0x7ffu);
    char *p = out;

    if (exponent == 0x7ffu) {
        if (mantissa != 0) {            /* Python writes every NaN as "nan" */
            memcpy(p, "nan", 3);
            return 3;
        }
        if (sign) *p++ = '-';
        memcpy(p, "inf", 3);
        return (int)(p - out) + 3;
    }
    if (sign) *p++ = '-';
    if (exponent == 0 && mantissa == 0) {
        memcpy(p, "0.0", 3);
        return (int)(p - out) + 3;
    }

    floating_decimal_64 v;
    if (d2d_small_int(mantissa, exponent, &v)) {
        /* an integer below 2^53: its decimal trailing zeros go to the exponent */
        for (;;) {
            const uint64_t q = div10(v.mantissa);
            if ((uint32_t)v.mantissa - 10 * (uint32_t)q != 0) break;
            v.mantissa = q;
            ++v.exponent;
        }
    } else {
        v = d2d(mantissa, exponent);
    }

    /* the digits, most significant first; the bytes after them are copied along and
     * overwritten (every copy below has a fixed size: no call to memcpy) */
    char digits[32] = {0};
    const int n = (int)decimalLength17(v.mantissa);
    write_digits(v.mantissa, digits + n);
    const int decpt = n + v.exponent;

    if (decpt > -4 && decpt <= 16) {
        if (decpt <= 0) {                         /* 0.000ddd: at most three zeros */
            memcpy(p, "0.000000", 8);
            p += 2 - decpt;
            memcpy(p, digits, 24);                /* n <= 17 */
            p += n;
        } else if (decpt < n) {                   /* dd.ddd: decpt <= 16, n - decpt <= 16 */
            memcpy(p, digits, 16);
            p[decpt] = '.';
            memcpy(p + decpt + 1, digits + decpt, 16);
            p += n + 1;
        } else {                                  /* ddd00.0: n <= decpt <= 16 */
            memcpy(p, digits, 16);
            memset(p + n, '0', 16);
            p += decpt;
            *p++ = '.';
            *p++ = '0';
        }
        return (int)(p - out);
    }
    *p++ = digits[0];                             /* d.ddde+XX */
    if (n > 1) {
        *p++ = '.';
        memcpy(p, digits + 1, 16);
        p += n - 1;
    }
    int e = decpt - 1;
    *p++ = 'e';
    *p++ = e < 0 ? '-' : '+';
    if (e < 0) e = -e;
    if (e >= 100) {
        *p++ = (char)('0' + e / 100);
        e %= 100;
    }
    *p++ = (char)('0' + e / 10);
    *p++ = (char)('0' + e % 10);
    return (int)(p - out);
}

/* The bytes nnhfc_csv_rows needs at most for rows x cols cells. */
int64_t nnhfc_csv_capacity(int64_t rows, int64_t cols)
{
    return rows * (cols * (NNHFC_CELL_MAX + 1) + 2) + NNHFC_SLACK;
}

/*
 * Rows [0, rows) of a table of doubles (row r, column c at data[r * stride + c])
 * as CSV lines into out, which holds cap bytes. Returns the bytes written, or -1
 * if cap is below nnhfc_csv_capacity(rows, cols) (nothing is written then).
 */
int64_t nnhfc_csv_rows(const double *data, int64_t rows, int64_t cols, int64_t stride,
                       char *out, int64_t cap)
{
    if (rows < 0 || cols < 0 || cap < nnhfc_csv_capacity(rows, cols)) return -1;
    char *p = out;
    for (int64_t r = 0; r < rows; r++) {
        const double *row = data + r * stride;
        for (int64_t c = 0; c < cols; c++) {
            if (c) *p++ = ',';
            p += repr_double(row[c], p);
        }
        *p++ = '\r';
        *p++ = '\n';
    }
    return (int64_t)(p - out);
}

/* repr of one double into out (NNHFC_CELL_MAX bytes), for tests: the bytes written. */
int64_t nnhfc_repr(double x, char *out)
{
    return repr_double(x, out);
}

/* repr of n doubles, each cell followed by '\n', for tests against Python's repr. */
int64_t nnhfc_repr_lines(const double *x, int64_t n, char *out, int64_t cap)
{
    if (n < 0 || cap < n * (NNHFC_CELL_MAX + 1) + NNHFC_SLACK) return -1;
    char *p = out;
    for (int64_t i = 0; i < n; i++) {
        p += repr_double(x[i], p);
        *p++ = '\n';
    }
    return (int64_t)(p - out);
}
