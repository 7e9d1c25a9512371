; pam_v2.asm - PIC16F877A firmware of the pneumatic muscle rig, serial protocol v2.
;
; What it does (docs/interfaces.md, "Serial link"; firmware/README.md):
;   - after any reset (power-up, brown-out, watchdog, MCLR): tap 000 (vented) on the
;     digipot before anything else;
;   - streams 17-byte frames "AddddNnnnMmmmH789" back to back (main loop, frame.inc);
;   - receives "T###\n" / "V\n" by interrupt and applies them on receipt (parser.inc);
;   - vents when no valid command came for 0.5 s (Timer1 / CCP1 tick, parser.inc);
;   - the watchdog (on in the configuration word, ~144 ms with the 1:8 prescaler, at
;     least 56 ms) is cleared once per frame (17.7 ms at 9600 baud), so a hung loop
;     resets to the vented state.
;
; Build (gputils): gpasm -p p16f877a -D CLOCK_MHZ=4 pam_v2.asm   (or =20); see Makefile.

        list    p=16f877a, r=dec
        errorlevel -302                 ; "not in bank 0": banks are switched by hand
#include <p16f877a.inc>
#include "config.inc"
#include "ram.inc"

        org     0x000
        goto    reset

;-----------------------------------------------------------------------------------------
; Interrupt routine: receive (every waiting byte), then the 10 ms host-silence tick.
;   Saves W, STATUS, PCLATH, FSR in shared RAM; works in bank 0.
;   Cycles: 16 of entry and exit; + usart_receive per byte (at most ~62 + 186 when the
;   byte completes a command); + silence_tick (7, 181 when it vents).
;-----------------------------------------------------------------------------------------
        org     0x004
isr
        movwf   w_save
        swapf   STATUS, W
        clrf    STATUS                  ; bank 0, IRP 0
        movwf   status_save
        movf    PCLATH, W
        movwf   pclath_save
        clrf    PCLATH
        movf    FSR, W
        movwf   fsr_save
        call    usart_receive
        btfss   PIR1, CCP1IF
        goto    isr_exit
        bcf     PIR1, CCP1IF
        call    silence_tick
isr_exit
        movf    fsr_save, W
        movwf   FSR
        movf    pclath_save, W
        movwf   PCLATH
        swapf   status_save, W
        movwf   STATUS
        swapf   w_save, F
        swapf   w_save, W               ; W back without touching STATUS
        retfie

;-----------------------------------------------------------------------------------------
; reset - vent first, then set up the peripherals, then stream.
;   Cycles: ~230 before the first frame's ADC read (tap 000 on the digipot after ~190)
;-----------------------------------------------------------------------------------------
reset
        clrf    STATUS                  ; bank 0
        clrf    INTCON                  ; no interrupts until all is set up
        movlw   1 << SPI_CS             ; chip select idle high, clock and data low
        movwf   PORTC
        bsf     STATUS, RP0             ; bank 1
        movlw   b'11000000'             ; RC7/RC6 for the USART, RC5..RC0 outputs
        movwf   TRISC
        movlw   0xFF
        movwf   TRISA                   ; RA1 is the Hall sensor input
        movlw   b'10001011'             ; no PORTB pull-ups, prescaler 1:8 to the watchdog
        movwf   OPTION_REG
        bcf     STATUS, RP0             ; bank 0
        clrf    tap                     ; vented, before anything else
        call    digipot_write
        clrf    silence_ticks           ; nothing held: no host-silence vent pending
        clrf    rx_len
        clrf    rx_discard
        call    counter_init
        call    adc_init
        call    usart_init
        call    tick_init
        bsf     INTCON, PEIE
        bsf     INTCON, GIE

main_loop
        clrwdt                          ; once per frame: a hung loop times out
        call    send_frame
        goto    main_loop

;-----------------------------------------------------------------------------------------
; tick_init - Timer1 at Fosc/4, 1:1; CCP1 compare with special event trigger: Timer1
;   restarts and CCP1IF rises every TICK_CYCLES (10 ms); its interrupt enabled.
;   Uses:   W.   Banks: called in bank 0, returns in bank 0.   Cycles: 16 incl. call/return
;-----------------------------------------------------------------------------------------
tick_init
        clrf    TMR1L
        clrf    TMR1H
        movlw   low TICK_CYCLES
        movwf   CCPR1L
        movlw   high TICK_CYCLES
        movwf   CCPR1H
        movlw   b'00001011'             ; compare, special event trigger
        movwf   CCP1CON
        bcf     PIR1, CCP1IF
        bsf     STATUS, RP0
        bsf     PIE1, CCP1IE
        bcf     STATUS, RP0
        movlw   b'00000001'             ; Timer1 on, internal clock, prescaler 1:1
        movwf   T1CON
        return

#include "usart.inc"
#include "adc.inc"
#include "digipot.inc"
#include "parser.inc"
#include "frame.inc"

        end
