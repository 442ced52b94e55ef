/*
 * myogen: the Q31 envelope biquad (CMSIS arm_biquad_cas_df1_32x64_q31, one
 * stage) over a whole stream: the fast path of myogen/biquad_q31.py's
 * filter_q31_python, which stays the readable reference.
 *
 * The integers are the reference's, which are the generated firmware's
 * (templates/myogen.c.j2, myogen_biquad_step):
 *   acc  = b0 x[n] + b1 x[n-1] + b2 x[n-2] + mult32x64(y1, c1) + mult32x64(y2, c2)
 *   y1'  = acc << (post_shift + 1)                 (Q63 state)
 *   out  = (int32) (acc >> (32 - (post_shift + 1)))  (Q31 output)
 *   mult32x64(y, c) = ((low32(y) * c) >> 32) + (y >> 32) * c, low32 unsigned.
 *
 * The Python loop computes in numpy int64, whose products, sums and left
 * shifts wrap modulo 2^64 and whose astype(int32) wraps modulo 2^32. To give
 * the same integers for every input -- without signed overflow, which is
 * undefined in C -- products, sums and left shifts are done on uint64_t
 * (defined to wrap), and the two places where the sign matters are written
 * out portably:
 *   - asr(): arithmetic right shift, floor(v / 2^s), as Python's and numpy's
 *     >> on negative integers; for v < 0 it is ~(~v >> s), so no right shift
 *     of a negative value is needed (compilers emit one sar for it);
 *   - s64()/s32(): two's-complement reinterpretation of a wrapped unsigned
 *     value, without the implementation-defined out-of-range conversion.
 * Inside the filter's valid domain (|x| < 2^31, a stable section) nothing
 * wraps at all and these are the firmware's exact 64-bit operations.
 *
 * Layout: x is n x width int64 (time-major, row-major), y is n x width int32,
 * state is 4 x width int64: x[n-1], x[n-2], y[n-1] (Q63), y[n-2] (Q63),
 * read at the start and written back at the end, so a stream can be filtered
 * in pieces exactly as in one call.
 */
#include <stdint.h>

static int64_t s64(uint64_t u)
{
    return u <= (uint64_t)INT64_MAX ? (int64_t)u : -(int64_t)(~u) - 1;
}

static int32_t s32(uint32_t u)
{
    return u <= (uint32_t)INT32_MAX ? (int32_t)u : -(int32_t)(~u) - 1;
}

static int64_t asr(int64_t v, unsigned s)
{
    return v >= 0 ? v >> s : ~(~v >> s);
}

/* mult32x64 on wrapped 64-bit values: the result as uint64_t (mod 2^64). */
static uint64_t mult32x64(int64_t y, uint64_t c)
{
    uint64_t low = ((uint64_t)y & UINT64_C(0xFFFFFFFF)) * c;
    uint64_t high = (uint64_t)asr(y, 32) * c;
    return (uint64_t)asr(s64(low), 32) + high;
}

void myogen_biquad_q31(const int64_t *x, int32_t *y, int64_t n, int64_t width,
                       const int64_t *coeffs, int64_t post_shift, int64_t *state)
{
    const uint64_t b0 = (uint64_t)coeffs[0], b1 = (uint64_t)coeffs[1], b2 = (uint64_t)coeffs[2];
    const uint64_t c1 = (uint64_t)coeffs[3], c2 = (uint64_t)coeffs[4];
    const unsigned shift = (unsigned)(post_shift + 1);
    const unsigned out_shift = 32u - shift;
    int64_t *x1 = state, *x2 = state + width, *y1 = state + 2 * width, *y2 = state + 3 * width;
    for (int64_t t = 0; t < n; ++t) {
        const int64_t *xt = x + t * width;
        int32_t *yt = y + t * width;
        for (int64_t j = 0; j < width; ++j) {
            uint64_t acc = (uint64_t)xt[j] * b0 + (uint64_t)x1[j] * b1 + (uint64_t)x2[j] * b2;
            acc += mult32x64(y1[j], c1) + mult32x64(y2[j], c2);
            x2[j] = x1[j];
            x1[j] = xt[j];
            y2[j] = y1[j];
            y1[j] = s64(acc << shift);
            yt[j] = s32((uint32_t)(uint64_t)asr(s64(acc), out_shift));
        }
    }
}
