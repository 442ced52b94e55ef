/* Serialise a myogen_result_t as the 10-byte little-endian stream record
 * '<BBHHi': gesture, reserved (0), scale_q15, prototype, magnitude.
 * Shared by the host runners so every target writes the same bytes. */
#ifndef MYOGEN_RECORD_H
#define MYOGEN_RECORD_H

#include <stdint.h>

#include "myogen.h"

#define MYOGEN_RECORD_SIZE 10

static inline void myogen_pack_record(uint8_t r[MYOGEN_RECORD_SIZE], const myogen_result_t *res)
{
    uint32_t mag = (uint32_t)res->magnitude;
    r[0] = res->gesture;
    r[1] = 0;
    r[2] = (uint8_t)(res->scale_q15 & 0xFFu);
    r[3] = (uint8_t)(res->scale_q15 >> 8);
    r[4] = (uint8_t)(res->prototype & 0xFFu);
    r[5] = (uint8_t)(res->prototype >> 8);
    r[6] = (uint8_t)(mag & 0xFFu);
    r[7] = (uint8_t)((mag >> 8) & 0xFFu);
    r[8] = (uint8_t)((mag >> 16) & 0xFFu);
    r[9] = (uint8_t)(mag >> 24);
}

/* Run n frames from power-up; records must hold n * MYOGEN_RECORD_SIZE bytes. */
static inline void myogen_run_stream(const int8_t *frames, uint32_t n, uint8_t *records)
{
    myogen_state_t state;
    myogen_result_t result;
    myogen_init(&state);
    for (uint32_t k = 0; k < n; ++k) {
        myogen_step(&state, frames + (uint32_t)MYOGEN_CHANNELS * k, &result);
        myogen_pack_record(records + (uint32_t)MYOGEN_RECORD_SIZE * k, &result);
    }
}

#endif /* MYOGEN_RECORD_H */
