/*
 * app.c - myogen's board-independent main loop.
 *
 * Reads one EMG frame per tick from the board, runs the generated predictor
 * (myogen_step) on it and hands the result back to the board. Nothing here
 * touches hardware; see board.h for the interface a board implements.
 * This file is compiled with exactly the same flags for every board.
 */
#include "board.h"

myogen_state_t myogen_app_state;
myogen_result_t myogen_app_result;
int8_t myogen_app_frame[MYOGEN_CHANNELS];
volatile uint32_t myogen_app_frames;

int main(void)
{
    int code = BOARD_EXIT_OK;

    if (board_init() < 0) {
        board_exit(BOARD_EXIT_INIT);
    }
    myogen_init(&myogen_app_state);
    myogen_app_frames = 0u;

    for (;;) {
        int rc;

        board_wait_frame_tick();
        rc = board_read_frame(myogen_app_frame);
        if (rc == 0) {
            break; /* end of stream */
        }
        if (rc < 0) {
            code = BOARD_EXIT_READ;
            break;
        }
        myogen_step(&myogen_app_state, myogen_app_frame, &myogen_app_result);
        if (board_write_result(&myogen_app_result) < 0) {
            code = BOARD_EXIT_WRITE;
            break;
        }
        myogen_app_frames = myogen_app_frames + 1u;
    }
    board_exit(code);
}
