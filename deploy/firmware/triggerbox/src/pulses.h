/* Timer1 pulse train: fast PWM mode 14 (TOP = ICR1) drives OC1A in hardware, so the period
 * is exact to the crystal; the compare-match interrupt counts each pulse as it ends and
 * stops an exact burst before the next rising edge. */
#ifndef TRIGGERBOX_PULSES_H
#define TRIGGERBOX_PULSES_H

#include <stdint.h>

#define PULSES_MAX_RATE_MHZ 10000000UL /* 10 kHz */
#define PULSES_MIN_EDGE_CYCLES 640 /* 40 µs: the burst-stop ISR runs within the low phase */

struct timer_plan {
	uint8_t clock_select; /* CS12:0 bits of the prescaler */
	uint16_t prescaler;
	uint32_t ticks; /* a period, 2..65536 */
	uint32_t high_ticks;
};

void pulses_init(void);
/* 0 when the rate (millihertz) and duty (/65536) are reachable; fills plan. */
int8_t pulses_plan(uint32_t rate_mhz, uint16_t duty, struct timer_plan *plan);
uint32_t pulses_min_rate_mhz(void);
/* Loads the timer with the output low, the first rising edge one tick after the start. */
void pulses_arm(const struct timer_plan *plan);
/* Starts the armed timer: pulses = 0 free-running, else an exact burst. */
void pulses_start(uint32_t pulses);
/* Stops at once and drives the output low; returns the pulses completed. */
uint32_t pulses_stop(void);
uint8_t pulses_running(void);
uint32_t pulses_count(void);
uint32_t pulses_target(void);
/* Index of the last pulse whose rising edge has passed; 0xFFFFFFFF before the first.
 * Call with interrupts off. */
uint32_t pulses_index_isr(void);
/* Set once when a burst completed (cleared by reading). */
uint8_t pulses_take_burst_done(void);
uint8_t pulses_burst_pending(void);
void pulses_set_sync_code(uint8_t enabled);
uint8_t pulses_sync_code(void);

#endif
