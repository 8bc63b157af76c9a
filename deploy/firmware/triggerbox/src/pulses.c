#include "pulses.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <util/atomic.h>

#include "board.h"

#define SYNC_BLOCK 40
#define SYNC_MARKER 4
#define SYNC_BITS 16
#define TIMER_MAX_TICKS 65536UL

static const uint16_t prescalers[] = {1, 8, 64, 256, 1024};
static const uint8_t clock_selects[] = {1, 2, 3, 4, 5};

static volatile uint32_t count; /* rising edges since ARM */
static volatile uint32_t target; /* 0: free-running */
static volatile uint8_t running, burst_done, sync_enabled = 1;
static volatile uint8_t sync_position; /* pulse index mod 40 of the next pulse */
static volatile uint16_t sync_block; /* pulse index / 40 of the next pulse */
static uint8_t clock_select;
static uint16_t compare_top; /* OCR1A: the last tick of the high phase */

void pulses_init(void)
{
	PULSE_PORT &= ~_BV(PULSE_BIT);
	PULSE_DDR |= _BV(PULSE_BIT);
	SYNC_PORT &= ~_BV(SYNC_BIT);
	SYNC_DDR |= _BV(SYNC_BIT);
	TCCR1A = 0;
	TCCR1B = 0;
	TIMSK1 = 0;
}

uint32_t pulses_min_rate_mhz(void)
{
	return (F_CPU * 1000ULL + TIMER_MAX_TICKS * 1024 - 1) / (TIMER_MAX_TICKS * 1024);
}

int8_t pulses_plan(uint32_t rate_mhz, uint16_t duty, struct timer_plan *plan)
{
	if (rate_mhz < pulses_min_rate_mhz() || rate_mhz > PULSES_MAX_RATE_MHZ || duty == 0)
		return -1;
	/* The smallest prescaler that fits the period in 16 bits: the finest resolution. */
	for (uint8_t i = 0; i < sizeof(prescalers) / sizeof(prescalers[0]); i++) {
		uint64_t divisor = (uint64_t)rate_mhz * prescalers[i];
		uint64_t ticks = (F_CPU * 1000ULL + divisor / 2) / divisor;
		if (ticks > TIMER_MAX_TICKS)
			continue;
		uint32_t high = ((uint32_t)ticks * duty + 32768UL) >> 16;
		if (high < 1)
			high = 1;
		if (high > ticks - 1)
			high = ticks - 1;
		uint32_t shorter = high < ticks - high ? high : ticks - high;
		if (shorter * prescalers[i] < PULSES_MIN_EDGE_CYCLES)
			return -1;
		plan->clock_select = clock_selects[i];
		plan->prescaler = prescalers[i];
		plan->ticks = ticks;
		plan->high_ticks = high;
		return 0;
	}
	return -1;
}

static uint8_t sync_level(uint8_t position, uint16_t block)
{
	if (position < SYNC_MARKER)
		return position < SYNC_MARKER - 1; /* on, on, on, off */
	uint8_t symbol = position - SYNC_MARKER;
	if (symbol >= 2 * SYNC_BITS)
		return 0;
	uint8_t bit = (block >> (SYNC_BITS - 1 - symbol / 2)) & 1;
	return (symbol & 1) ? !bit : bit; /* Manchester: 1 = on, off; 0 = off, on */
}

static void sync_show(void)
{
	if (sync_enabled && sync_level(sync_position, sync_block))
		SYNC_PORT |= _BV(SYNC_BIT);
	else
		SYNC_PORT &= ~_BV(SYNC_BIT);
}

static void timer_halt(void)
{
	TCCR1B = _BV(WGM13) | _BV(WGM12); /* no clock */
	TCCR1A = _BV(WGM11); /* OC1A disconnected: the pin follows PORT, which is low */
	running = 0;
}

void pulses_arm(const struct timer_plan *plan)
{
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
		TIMSK1 = 0;
		TCCR1B = 0;
		TCCR1A = _BV(WGM11); /* fast PWM, TOP = ICR1, OC1A disconnected, no clock */
		TCCR1B = _BV(WGM13) | _BV(WGM12);
		ICR1 = plan->ticks - 1;
		compare_top = plan->high_ticks - 1;
		OCR1A = compare_top; /* buffered: takes effect at the first BOTTOM, before it matters */
		clock_select = plan->clock_select;
		TCNT1 = plan->ticks - 1; /* at TOP: the first tick wraps to BOTTOM and sets OC1A */
		TIFR1 = _BV(OCF1A) | _BV(TOV1);
		TIMSK1 = _BV(OCIE1A);
		count = 0;
		target = 0;
		running = 0;
		burst_done = 0;
		sync_position = 0;
		sync_block = 0;
	}
	SYNC_PORT &= ~_BV(SYNC_BIT);
}

void pulses_start(uint32_t pulses)
{
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
		target = pulses;
		running = 1;
		sync_show(); /* the LED level of pulse 0 is up before its rising edge */
		TCCR1A = _BV(COM1A1) | _BV(WGM11); /* set at BOTTOM, clear at compare match */
		TCCR1B = _BV(WGM13) | _BV(WGM12) | clock_select;
	}
}

/* Pulse `count` ended (its falling edge): count it, end a burst, show the next sync level. */
ISR(TIMER1_COMPA_vect)
{
	uint32_t done = count + 1;
	count = done;
	if (target && done >= target) {
		timer_halt();
		burst_done = 1;
		SYNC_PORT &= ~_BV(SYNC_BIT);
		return;
	}
	if (++sync_position == SYNC_BLOCK) {
		sync_position = 0;
		sync_block++;
	}
	sync_show();
}

static uint8_t in_high_phase(void)
{
	return running && !(TIFR1 & _BV(OCF1A)) && TCNT1 <= compare_top;
}

uint32_t pulses_stop(void)
{
	uint32_t emitted;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
		/* A pulse whose rising edge went out counts, even when this cuts it short. */
		uint8_t started = in_high_phase() || (running && (TIFR1 & _BV(OCF1A)));
		if (running) {
			timer_halt();
			TIFR1 = _BV(OCF1A);
			if (started)
				count++;
		}
		emitted = count;
		SYNC_PORT &= ~_BV(SYNC_BIT);
	}
	return emitted;
}

uint32_t pulses_index_isr(void)
{
	uint32_t completed = count + ((running && (TIFR1 & _BV(OCF1A))) ? 1 : 0);
	if (in_high_phase())
		return completed;
	return completed ? completed - 1 : 0xFFFFFFFFUL;
}

uint8_t pulses_running(void)
{
	return running;
}

uint32_t pulses_count(void)
{
	uint32_t value;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { value = count; }
	return value;
}

uint32_t pulses_target(void)
{
	uint32_t value;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { value = target; }
	return value;
}

uint8_t pulses_take_burst_done(void)
{
	uint8_t done;
	ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
		done = burst_done;
		burst_done = 0;
	}
	return done;
}

uint8_t pulses_burst_pending(void)
{
	return burst_done;
}

void pulses_set_sync_code(uint8_t enabled)
{
	sync_enabled = enabled;
	if (!enabled)
		SYNC_PORT &= ~_BV(SYNC_BIT);
}

uint8_t pulses_sync_code(void)
{
	return sync_enabled;
}
