/* Host runner: the generated predictor as a plain program, for sanitizer
 * builds (-fsanitize=address,undefined) and anyone without Python.
 *   myogen-host INPUT OUTPUT
 * INPUT: raw int8 frames, MYOGEN_CHANNELS bytes each; OUTPUT: 10-byte records.
 * Exit status: 0 ok, 2 usage, 3 I/O error. */
#include <stdio.h>
#include <stdlib.h>

#include "record.h"

#define BLOCK_FRAMES 1024u

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s INPUT OUTPUT\n", argv[0]);
        return 2;
    }
    FILE *in = fopen(argv[1], "rb");
    FILE *out = fopen(argv[2], "wb");
    if (in == NULL || out == NULL) {
        fprintf(stderr, "myogen-host: cannot open %s\n", in == NULL ? argv[1] : argv[2]);
        return 3;
    }
    static int8_t frames[BLOCK_FRAMES * MYOGEN_CHANNELS];
    static uint8_t records[BLOCK_FRAMES * MYOGEN_RECORD_SIZE];
    myogen_state_t state;
    myogen_result_t result;
    myogen_init(&state);
    for (;;) {
        size_t got = fread(frames, MYOGEN_CHANNELS, BLOCK_FRAMES, in);
        for (size_t k = 0; k < got; ++k) {
            myogen_step(&state, frames + MYOGEN_CHANNELS * k, &result);
            myogen_pack_record(records + MYOGEN_RECORD_SIZE * k, &result);
        }
        if (fwrite(records, MYOGEN_RECORD_SIZE, got, out) != got) {
            fprintf(stderr, "myogen-host: write error\n");
            return 3;
        }
        if (got < BLOCK_FRAMES) {
            break;
        }
    }
    int bad = ferror(in);
    fclose(in);
    if (fclose(out) != 0 || bad) {
        fprintf(stderr, "myogen-host: I/O error\n");
        return 3;
    }
    return 0;
}
