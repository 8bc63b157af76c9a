#include "clock.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#define TICKS_PER_MS 250 /* 16 MHz / 64 = 250 kHz */
#define US_PER_TICK (64000000UL / F_CPU)

#if F_CPU != 16000000UL
#error "the 1 ms tick assumes a 16 MHz clock"
#endif

static volatile uint32_t ms_count;

void clock_init(void)
{
	TCCR0A = _BV(WGM01); /* CTC: TOP = OCR0A */
	OCR0A = TICKS_PER_MS - 1;
	TIMSK0 = _BV(OCIE0A);
	TCCR0B = _BV(CS01) | _BV(CS00); /* prescaler 64 */
}

ISR(TIMER0_COMPA_vect)
{
	ms_count++;
}

uint32_t clock_ms(void)
{
	uint32_t now;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = ms_count; }
	return now;
}

struct clock_stamp clock_stamp_isr(void)
{
	struct clock_stamp stamp = {ms_count, TCNT0};
	/* A tick that wrapped since the ISR was blocked is pending, not yet counted. */
	if ((TIFR0 & _BV(OCF0A)) && stamp.ticks < TICKS_PER_MS - 1)
		stamp.ms++;
	return stamp;
}

uint32_t clock_stamp_us(struct clock_stamp stamp)
{
	return stamp.ms * 1000UL + (uint32_t)stamp.ticks * US_PER_TICK;
}

uint32_t clock_us(void)
{
	struct clock_stamp stamp;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { stamp = clock_stamp_isr(); }
	return clock_stamp_us(stamp);
}
