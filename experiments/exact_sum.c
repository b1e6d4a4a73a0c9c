/*
 * The exact sum of doubles, in blocks: experiments/summary.py's ExactSum adds each block
 * of a run's squares here (one call, without the GIL) and rounds the sum once, in Python.
 *
 * Every finite double is m * 2^(b - 1074) with m an integer below 2^53 and 0 <= b <= 2045
 * (b = 0 for the subnormals). The sum is kept as an integer in units of 2^-1074, in limbs
 * of 32 bits: limb i holds the bits 32 i .. 32 i + 31 of it, as a signed 64-bit count that
 * takes any 2^30 additions of a 32-bit part before it could overflow; a carry pass after
 * every call (or every 2^20 values) brings each limb below the top back into [0, 2^32),
 * the top one keeping the sign. The sum is then exact whatever the order of the values.
 * NaN, +inf and -inf are counted apart (the three slots after the limbs).
 *
 * The accumulator is NNHFC_SUM_SLOTS int64_t, zeroed by the caller.
 */

#include <stdint.h>
#include <string.h>

/* limbs: 2046 + 53 bits of position and value, plus room for the carries of the top */
#define NNHFC_SUM_LIMBS 68
#define NNHFC_SUM_SLOTS (NNHFC_SUM_LIMBS + 3)
#define NNHFC_SUM_NAN NNHFC_SUM_LIMBS
#define NNHFC_SUM_PINF (NNHFC_SUM_LIMBS + 1)
#define NNHFC_SUM_NINF (NNHFC_SUM_LIMBS + 2)

static void carry(int64_t *acc)
{
    for (int i = 0; i < NNHFC_SUM_LIMBS - 1; i++) {
        const int64_t c = acc[i] >> 32;        /* floor division: the low part is >= 0 */
        acc[i] -= c * ((int64_t)1 << 32);
        acc[i + 1] += c;
    }
}

/* The slots of the accumulator (for the caller's check of its array). */
int64_t nnhfc_sum_slots(void)
{
    return NNHFC_SUM_SLOTS;
}

/* Add x[0 .. n-1] to the accumulator acc. */
void nnhfc_sum_add(int64_t *acc, const double *x, int64_t n)
{
    int64_t since = 0;
    for (int64_t k = 0; k < n; k++) {
        uint64_t bits;
        memcpy(&bits, &x[k], sizeof bits);
        const int negative = (int)(bits >> 63);
        const uint32_t e = (uint32_t)(bits >> 52) & 0x7ffu;
        uint64_t m = bits & ((1ull << 52) - 1);
        if (e == 0x7ffu) {                       /* NaN or an infinity */
            acc[m ? NNHFC_SUM_NAN : negative ? NNHFC_SUM_NINF : NNHFC_SUM_PINF] += 1;
            continue;
        }
        uint32_t b = 0;                          /* x = m * 2^(b - 1074) */
        if (e) {
            m |= 1ull << 52;
            b = e - 1;
        }
        if (!m) continue;
        const uint32_t i = b >> 5, s = b & 31;
        /* m << s spans at most 85 bits: three 32-bit parts */
        const uint64_t lo = (m << s) & 0xffffffffull;
        const uint64_t mid = (s ? (m >> (32 - s)) : (m >> 32)) & 0xffffffffull;
        const uint64_t hi = s ? (m >> (64 - s)) : 0;
        if (negative) {
            acc[i] -= (int64_t)lo;
            acc[i + 1] -= (int64_t)mid;
            acc[i + 2] -= (int64_t)hi;
        } else {
            acc[i] += (int64_t)lo;
            acc[i + 1] += (int64_t)mid;
            acc[i + 2] += (int64_t)hi;
        }
        if (++since == (1 << 20)) {
            carry(acc);
            since = 0;
        }
    }
    carry(acc);
}
