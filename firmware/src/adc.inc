; adc.inc - the Hall sensor on RA1 (AN1), 10-bit, right justified, VDD/VSS references.

;-----------------------------------------------------------------------------------------
; adc_init - AN0..AN4 analog, VDD reference, right justified (ADCON1 = 0x82 as the seed),
;   channel AN1 selected and the converter on (ADCON0_VALUE: clock per config.inc).
;   Uses:   W
;   Banks:  called in bank 0, returns in bank 0
;   Cycles: 8 incl. call/return
;-----------------------------------------------------------------------------------------
adc_init
        bsf     STATUS, RP0
        movlw   0x82
        movwf   ADCON1
        bcf     STATUS, RP0
        movlw   ADCON0_VALUE
        movwf   ADCON0
        return

;-----------------------------------------------------------------------------------------
; adc_read - one conversion of AN1 into adc_h:adc_l.
;   The channel never changes, so the hold capacitor charges from the end of one
;   conversion to the next (a frame, >= 1.5 ms); the wait here still gives the data
;   sheet's acquisition time (TACQ = 19.72 us at 50 C, 10 kohm source) before GO, so
;   the first conversion after reset is right too.
;   Out:    adc_h:adc_l (0..1023)
;   Uses:   W, delay_count
;   Banks:  bank 0 (bank 1 for ADRESL, back to 0)
;   Cycles: 4 MHz: 25 (wait) + 12 TAD = 24 + ~12 = ~61 us; 20 MHz: 106 + 96 + 12 = ~214
;           cycles = ~43 us
;-----------------------------------------------------------------------------------------
adc_read
        movlw   ACQ_COUNT
        movwf   delay_count
adc_acquire
        decfsz  delay_count, F
        goto    adc_acquire
        bsf     ADCON0, GO
adc_wait
        btfsc   ADCON0, GO              ; cleared by the converter when done
        goto    adc_wait
        movf    ADRESH, W
        movwf   adc_h
        bsf     STATUS, RP0
        movf    ADRESL, W
        bcf     STATUS, RP0
        movwf   adc_l
        return
