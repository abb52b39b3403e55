#include "cobs.h"

namespace softpneu {

size_t cobs_encode(const uint8_t* in, size_t n, uint8_t* out, size_t cap) {
    if (cap == 0) return 0;
    size_t code_at = 0;  // where the current block's code byte goes (always < cap)
    size_t o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; ++i) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o;
            if (++o > cap) return 0;
            code = 1;
            continue;
        }
        if (o >= cap) return 0;
        out[o++] = in[i];
        if (++code == 0xFF) {
            out[code_at] = code;
            if (i + 1 == n) return o;  // a full block at the end: no trailing code byte (as Python's)
            code_at = o;
            if (++o > cap) return 0;
            code = 1;
        }
    }
    out[code_at] = code;
    return o;
}

bool cobs_decode(const uint8_t* in, size_t n, uint8_t* out, size_t cap, size_t* out_n) {
    size_t i = 0;
    size_t o = 0;
    *out_n = 0;
    if (n == 0) return true;
    for (;;) {
        const uint8_t code = in[i];
        if (code == 0) return false;
        ++i;
        const size_t end = i + code - 1;
        if (end > n) return false;  // the length code runs past the end
        for (; i < end; ++i) {
            if (in[i] == 0) return false;
            if (o >= cap) return false;
            out[o++] = in[i];
        }
        if (i < n) {
            if (code < 0xFF) {
                if (o >= cap) return false;
                out[o++] = 0;
            }
        } else {
            break;
        }
    }
    *out_n = o;
    return true;
}

}  // namespace softpneu
