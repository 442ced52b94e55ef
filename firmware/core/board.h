/*
 * board.h - the interface between myogen's board-independent main loop
 * (firmware/core/app.c) and one board.
 *
 * The predictor core (the generated myogen.c) never touches hardware: it is
 * a pure function of its state and one EMG frame. Everything that talks to
 * hardware or to a host lives behind the six functions below. A board port
 * (firmware/boards/<board>/) implements them; the MK22 port provides weak
 * defaults so a user only overrides what their board needs (see
 * firmware/README.md).
 *
 * The main loop is:
 *
 *     if (board_init() < 0) board_exit(BOARD_EXIT_INIT);
 *     myogen_init(&state);
 *     for (;;) {
 *         board_wait_frame_tick();              returns when the next frame is due
 *         rc = board_read_frame(frame);         1 frame read / 0 end of stream / <0 error
 *         if (rc <= 0) break;
 *         myogen_step(&state, frame, &result);
 *         if (board_write_result(&result) < 0) break;
 *     }
 *     board_exit(code);
 */
#ifndef MYOGEN_BOARD_H
#define MYOGEN_BOARD_H

#include <stdint.h>

#include "myogen.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Exit codes passed to board_exit(); under QEMU they become the process's
 * exit status (semihosting SYS_EXIT_EXTENDED). */
#define BOARD_EXIT_OK    0 /* the stream ended normally */
#define BOARD_EXIT_INIT  1 /* board_init() failed (QEMU: command line, opening a file) */
#define BOARD_EXIT_READ  2 /* board_read_frame() failed (QEMU: I/O error, partial last frame) */
#define BOARD_EXIT_WRITE 3 /* board_write_result() or the final flush failed */

/* Bring up clocks, the frame timer, the EMG source and the result sink.
 * Returns 0 on success, a negative value on failure. */
int board_init(void);

/* Return when the next frame is due (MK22: the next 200 Hz SysTick tick).
 * A board that is fed by its source (QEMU: a file) returns at once.
 *
 * A board that samples in real time defines MYOGEN_BOARD_FRAME_RATE_HZ in
 * its board.c and refuses, with #error, a model whose MYOGEN_SAMPLE_RATE_HZ
 * (from the generated myogen_model.h) differs: the envelope filter is
 * designed for the rate the model was trained at. myogen's build reads the
 * same define to refuse such a build before compiling. The rate is not
 * defined here: this header is compiled identically for every board. */
void board_wait_frame_tick(void);

/* Fill emg[0..MYOGEN_CHANNELS-1] with the next raw int8 frame.
 * Returns 1 when a frame was read, 0 at the end of the stream (a live
 * armband never ends), a negative value on error. */
int board_read_frame(int8_t emg[MYOGEN_CHANNELS]);

/* Deliver one result (radio, UART, file, ...). 0 on success, <0 on error. */
int board_write_result(const myogen_result_t *result);

/* Flush and stop. Does not return. */
void board_exit(int code) __attribute__((noreturn));

/* The main loop's buffers, global so that a debugger, the benchmarks
 * (benchmarks/bench_firmware.py reads their addresses and sizes from the ELF)
 * and board code can see them. */
extern myogen_state_t myogen_app_state;
extern myogen_result_t myogen_app_result;
extern int8_t myogen_app_frame[MYOGEN_CHANNELS];
extern volatile uint32_t myogen_app_frames; /* frames processed so far */

int main(void);

#ifdef __cplusplus
}
#endif

#endif /* MYOGEN_BOARD_H */
