/* Input lines (lever, feeder, a recording system's sync): each level change is queued in
 * the pin-change ISR with the pulse index and the clock, and sent by the main loop. */
#ifndef TRIGGERBOX_INPUTS_H
#define TRIGGERBOX_INPUTS_H

#include <stdint.h>

#include "clock.h"

struct input_event {
	uint8_t line;
	uint8_t level;
	uint32_t pulse_index;
	struct clock_stamp stamp;
};

void inputs_init(void);
/* 1 and fills event when one is waiting. */
uint8_t inputs_take(struct input_event *event);
uint8_t inputs_pending(void);
/* Events lost because the queue was full. */
uint16_t inputs_dropped(void);

#endif
