/*
 * A minimal program of your own around myogen's generated predictor:
 *
 *     example FRAMES
 *
 * FRAMES holds raw int8 EMG frames, MYOGEN_CHANNELS bytes each (no header).
 * For every frame it prints one line: gesture scale_q15 prototype magnitude.
 */
#include <stdio.h>

#include "myogen.h"

int main(int argc, char **argv)
{
    myogen_state_t state;
    myogen_result_t result;
    int8_t frame[MYOGEN_CHANNELS];
    FILE *in;

    if (argc != 2) {
        fprintf(stderr, "usage: example FRAMES\n");
        return 2;
    }
    in = fopen(argv[1], "rb");
    if (in == NULL) {
        fprintf(stderr, "example: cannot open %s\n", argv[1]);
        return 1;
    }
    myogen_init(&state);
    while (fread(frame, 1, sizeof frame, in) == sizeof frame) {
        myogen_step(&state, frame, &result);
        printf("%u %u %u %ld\n", (unsigned)result.gesture, (unsigned)result.scale_q15,
               (unsigned)result.prototype, (long)result.magnitude);
    }
    fclose(in);
    return 0;
}
