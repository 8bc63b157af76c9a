/* Pins of the trigger box on an Arduino Uno (ATmega328P) or Mega 2560 (ATmega2560).
 *
 * Pulse output: OC1A, driven by Timer1's hardware PWM (exact period, no ISR jitter).
 * Sync LED:     the board LED on D13, blinks the frame-number code while enabled.
 * Input lines:  four pins on one pin-change interrupt, pull-ups on (switch to ground).
 */
#ifndef TRIGGERBOX_BOARD_H
#define TRIGGERBOX_BOARD_H

#include <avr/io.h>

#if defined(__AVR_ATmega328P__)
#define BOARD_NAME "OMS-TriggerBox/328P"
#define PULSE_DDR DDRB
#define PULSE_PORT PORTB
#define PULSE_BIT PB1 /* OC1A = Arduino D9 */
#define SYNC_DDR DDRB
#define SYNC_PORT PORTB
#define SYNC_BIT PB5 /* Arduino D13 */
#define INPUT_DDR DDRC
#define INPUT_PORT PORTC
#define INPUT_PIN PINC
#define INPUT_MASK 0x0F /* PC0..PC3 = Arduino A0..A3 */
#define INPUT_PCMSK PCMSK1
#define INPUT_PCIE PCIE1
#define INPUT_PCINT_vect PCINT1_vect
#define UART_RX_vect USART_RX_vect
#elif defined(__AVR_ATmega2560__)
#define BOARD_NAME "OMS-TriggerBox/2560"
#define PULSE_DDR DDRB
#define PULSE_PORT PORTB
#define PULSE_BIT PB5 /* OC1A = Arduino D11 */
#define SYNC_DDR DDRB
#define SYNC_PORT PORTB
#define SYNC_BIT PB7 /* Arduino D13 */
#define INPUT_DDR DDRK
#define INPUT_PORT PORTK
#define INPUT_PIN PINK
#define INPUT_MASK 0x0F /* PK0..PK3 = Arduino A8..A11 */
#define INPUT_PCMSK PCMSK2
#define INPUT_PCIE PCIE2
#define INPUT_PCINT_vect PCINT2_vect
#define UART_RX_vect USART0_RX_vect
#else
#error "trigger box firmware supports the ATmega328P and the ATmega2560"
#endif

#define INPUT_LINES 4

#endif
