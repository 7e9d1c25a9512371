; frame.inc - one 17-byte frame "AddddNnnnMmmmH789" (docs/interfaces.md):
;   dddd = ADC * 5000 >> 10 (millivolts, exactly the seed's arithmetic), nnn = the tap
;   applied when the frame's N field is built, mmm = frame counter mod 1000.
;
; Timing: the transmit register holds one byte while another is on the line, so a step
; that follows a tx_byte has a byte's time (1042 us at 9600 baud, 88 us = 440 cycles at
; 115200/20 MHz) before the line would idle. The longest step, the ADC read and the
; multiplication at the start of a frame (~400 cycles at 20 MHz), comes after the
; previous frame's last byte was loaded with its second last still on the line: two
; bytes' time. So frames leave back to back, as fast as the line carries them. The
; sample is taken two bytes before the frame starts.

;-----------------------------------------------------------------------------------------
; mv_compute - mv_h:mv_l = adc_h:adc_l * 5000 >> 10 (0..4995).
;   Shift and add over the 10 ADC bits into a 24-bit product; >> 10 keeps prod2:prod1 >> 2.
;   Uses:   W, mul_count, mcand0..2, prod0..2, adc_h:adc_l (destroyed)
;   Banks:  bank 0
;   Cycles: at most 10 x 27 + 30 = ~300 incl. call/return
;-----------------------------------------------------------------------------------------
mv_compute
        clrf    prod0
        clrf    prod1
        clrf    prod2
        movlw   low d'5000'
        movwf   mcand0
        movlw   high d'5000'
        movwf   mcand1
        clrf    mcand2
        movlw   d'10'
        movwf   mul_count
mv_bit
        btfss   adc_l, 0
        goto    mv_shift
        movf    mcand0, W               ; prod += mcand (24 bit, carries by incfsz)
        addwf   prod0, F
        movf    mcand1, W
        btfsc   STATUS, C
        incfsz  mcand1, W
        addwf   prod1, F
        movf    mcand2, W
        btfsc   STATUS, C
        incfsz  mcand2, W
        addwf   prod2, F
mv_shift
        bcf     STATUS, C
        rlf     mcand0, F
        rlf     mcand1, F
        rlf     mcand2, F
        bcf     STATUS, C
        rrf     adc_h, F
        rrf     adc_l, F
        decfsz  mul_count, F
        goto    mv_bit
        movf    prod2, W                ; >> 8 ...
        movwf   mv_h
        movf    prod1, W
        movwf   mv_l
        bcf     STATUS, C               ; ... >> 2 more
        rrf     mv_h, F
        rrf     mv_l, F
        bcf     STATUS, C
        rrf     mv_h, F
        rrf     mv_l, F
        return

; take_decade DIGIT, VALUE: DIGIT = ASCII count of VALUE in mv_h:mv_l, which keeps the
; remainder (repeated 16-bit subtraction; 10 cycles per count).
take_decade macro digit, value
        local   loop, done
        movlw   '0'
        movwf   digit
loop
        movlw   low value
        subwf   mv_l, F
        movlw   high value
        btfss   STATUS, C
        movlw   (high (value)) + 1      ; the borrow from the low byte
        subwf   mv_h, F
        btfss   STATUS, C
        goto    done                    ; went below zero: undo below
        incf    digit, F
        goto    loop
done
        movlw   low value
        addwf   mv_l, F
        btfsc   STATUS, C
        incf    mv_h, F
        movlw   high value
        addwf   mv_h, F
        endm

;-----------------------------------------------------------------------------------------
; mv_digits - digit_3..digit_0 = the four ASCII digits of mv_h:mv_l.
;   Uses:   W, mv_h:mv_l (destroyed), digit_3..0
;   Banks:  bank 0
;   Cycles: at most 5 x 10 + 10 x 10 + 10 x 10 + 30 = ~280 incl. call/return
;-----------------------------------------------------------------------------------------
mv_digits
        take_decade digit_3, d'1000'
        take_decade digit_2, d'100'
        take_decade digit_1, d'10'
        movf    mv_l, W
        addlw   '0'
        movwf   digit_0
        return

;-----------------------------------------------------------------------------------------
; tap_digits - tap_2..tap_0 = ASCII digits of the tap now applied (read once: the ISR may
;   change it meanwhile; the next frame shows that).
;   Uses:   W, tap_seen, tap_2..0
;   Banks:  bank 0
;   Cycles: at most 2 x 5 + 10 x 5 + 12 = ~72 incl. call/return
;-----------------------------------------------------------------------------------------
tap_digits
        movf    tap, W
        movwf   tap_seen
        movlw   '0'
        movwf   tap_2
        movwf   tap_1
tap_hundreds
        movlw   d'100'
        subwf   tap_seen, W             ; C set when tap_seen >= 100
        btfss   STATUS, C
        goto    tap_tens
        movwf   tap_seen
        incf    tap_2, F
        goto    tap_hundreds
tap_tens
        movlw   d'10'
        subwf   tap_seen, W
        btfss   STATUS, C
        goto    tap_ones
        movwf   tap_seen
        incf    tap_1, F
        goto    tap_tens
tap_ones
        movf    tap_seen, W
        addlw   '0'
        movwf   tap_0
        return

;-----------------------------------------------------------------------------------------
; counter_init / counter_next - the frame counter as three ASCII digits, 000..999, 000...
;   Uses:   W, count_2..0
;   Banks:  bank 0
;   Cycles: init 6; next at most 20 incl. call/return
;-----------------------------------------------------------------------------------------
counter_init
        movlw   '0'
        movwf   count_2
        movwf   count_1
        movwf   count_0
        return

counter_next
        incf    count_0, F
        movf    count_0, W
        xorlw   '9' + 1
        btfss   STATUS, Z
        return
        movlw   '0'
        movwf   count_0
        incf    count_1, F
        movf    count_1, W
        xorlw   '9' + 1
        btfss   STATUS, Z
        return
        movlw   '0'
        movwf   count_1
        incf    count_2, F
        movf    count_2, W
        xorlw   '9' + 1
        btfss   STATUS, Z
        return
        movlw   '0'
        movwf   count_2
        return

;-----------------------------------------------------------------------------------------
; send_frame - sample, then send one frame; returns with its last byte in TXREG.
;   Uses:   W and all of the above
;   Banks:  bank 0
;   Cycles: bound by the line: 17 bytes x 10 bits per baud (17.7 ms at 9600, 1.50 ms at
;           113636 baud)
;-----------------------------------------------------------------------------------------
send_frame
        call    adc_read
        call    mv_compute
        movlw   'A'
        call    tx_byte
        call    mv_digits
        movf    digit_3, W
        call    tx_byte
        movf    digit_2, W
        call    tx_byte
        movf    digit_1, W
        call    tx_byte
        movf    digit_0, W
        call    tx_byte
        movlw   'N'
        call    tx_byte
        call    tap_digits
        movf    tap_2, W
        call    tx_byte
        movf    tap_1, W
        call    tx_byte
        movf    tap_0, W
        call    tx_byte
        movlw   'M'
        call    tx_byte
        movf    count_2, W
        call    tx_byte
        movf    count_1, W
        call    tx_byte
        movf    count_0, W
        call    tx_byte
        movlw   'H'
        call    tx_byte
        movlw   '7'
        call    tx_byte
        movlw   '8'
        call    tx_byte
        movlw   '9'
        call    tx_byte
        goto    counter_next
