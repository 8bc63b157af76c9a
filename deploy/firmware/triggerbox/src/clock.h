/* Timer0: a 1 ms tick (CTC, prescaler 64, OCR0A 249 at 16 MHz) and a 4 µs clock from it. */
#ifndef TRIGGERBOX_CLOCK_H
#define TRIGGERBOX_CLOCK_H

#include <stdint.h>

void clock_init(void);
uint32_t clock_ms(void);
/* A raw reading for an ISR: the tick count and the timer within the tick. */
struct clock_stamp {
	uint32_t ms;
	uint8_t ticks; /* 4 µs each, 0..249 */
};
/* Call with interrupts off (inside an ISR). */
struct clock_stamp clock_stamp_isr(void);
/* Microseconds of a stamp (wraps every 2^32 µs, 71.6 minutes). */
uint32_t clock_stamp_us(struct clock_stamp stamp);
uint32_t clock_us(void);

#endif
