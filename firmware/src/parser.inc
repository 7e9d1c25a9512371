; parser.inc - host commands (docs/interfaces.md): "T###\n" sets the tap, "V\n" vents.
;
; Runs inside the receive interrupt, one byte at a time, so a command is applied as soon
; as its '\n' arrives, whatever the main loop is sending. The rules are those of the
; project's codec (pam_core.driver.codec.CommandParser), which the virtual PIC uses:
;   - a line ends at '\n'; carriage returns at its end are ignored ("T100\r\n" is T100);
;   - "T" + three digits 000..255 sets the tap, clamped to MAX_TAP (218, 6 bar);
;     "V" vents (tap 0); each resets the host-silence timer;
;   - anything else (a wrong length, a non-digit, a tap above 255, an empty line) is
;     dropped; a line longer than LINE_MAX bytes is dropped without waiting for its end
;     (then everything up to the next '\n' is dropped too); a byte with a framing error
;     or an overrun spoils its line the same way. None of these changes the tap or the
;     timer, and the receiver is always ready for the next line.

;-----------------------------------------------------------------------------------------
; parser_byte - take one received byte.
;   In:     W = the byte
;   Uses:   W, FSR, rx_byte, rx_len, rx_discard, rx_line; on a command see parser_line
;   Banks:  bank 0 (IRP 0: rx_line is in bank 0)
;   Cycles: at most 17 incl. call/return for a byte inside a line; parser_line for '\n'
;-----------------------------------------------------------------------------------------
parser_byte
        movwf   rx_byte
        xorlw   '\n'
        btfsc   STATUS, Z
        goto    parser_line
        btfsc   rx_discard, 0
        return                          ; inside a dropped line
        movf    rx_len, W
        xorlw   LINE_MAX
        btfsc   STATUS, Z
        goto    parser_spoil            ; longer than any command
        movf    rx_len, W
        addlw   rx_line
        movwf   FSR
        movf    rx_byte, W
        movwf   INDF
        incf    rx_len, F
        return

;-----------------------------------------------------------------------------------------
; parser_spoil - drop the line being received, up to and with its '\n'.
;   Uses:   rx_len, rx_discard.   Banks: bank 0.   Cycles: 5 incl. call/return
;-----------------------------------------------------------------------------------------
parser_spoil
        clrf    rx_len
        bsf     rx_discard, 0
        return

;-----------------------------------------------------------------------------------------
; parser_line - a '\n' came: apply the line if it is a command, then start a new line.
;   Uses:   W, FSR, rx_len, rx_discard, rx_line, rx_value; tap_apply on a command
;   Banks:  bank 0
;   Cycles: at most 52 to decide, plus tap_apply (digipot_write: 174) for a command
;-----------------------------------------------------------------------------------------
parser_line
        btfsc   rx_discard, 0
        goto    parser_next             ; the end of a dropped line
parser_strip                            ; drop trailing '\r's
        movf    rx_len, F
        btfsc   STATUS, Z
        goto    parser_next             ; empty line
        decf    rx_len, W
        addlw   rx_line
        movwf   FSR
        movf    INDF, W
        xorlw   '\r'
        btfss   STATUS, Z
        goto    parser_decode
        decf    rx_len, F
        goto    parser_strip
parser_decode
        movf    rx_len, W
        xorlw   d'1'
        btfsc   STATUS, Z
        goto    parser_vent
        movf    rx_len, W
        xorlw   d'4'
        btfss   STATUS, Z
        goto    parser_next             ; no command has that length
        movf    rx_line, W
        xorlw   'T'
        btfss   STATUS, Z
        goto    parser_next
        ; hundreds: '0'..'2'
        movf    rx_line+1, W
        addlw   -'0'
        movwf   rx_value
        sublw   d'2'                    ; C clear when the digit was above 2 (or not one)
        btfss   STATUS, C
        goto    parser_next
        movf    rx_value, W             ; 0, 1, 2 -> 0, 100, 200
        btfsc   STATUS, Z
        goto    parser_tens
        movlw   d'100'
        btfsc   rx_value, 1
        movlw   d'200'
        movwf   rx_value
parser_tens
        movf    rx_line+2, W
        call    parser_digit            ; W = 0..9, or C clear
        btfss   STATUS, C
        goto    parser_next
        movwf   rx_byte                 ; tens x 10 = x 8 + x 2
        bcf     STATUS, C
        rlf     rx_byte, F              ; x 2 (at most 18: C stays clear)
        movf    rx_byte, W
        rlf     rx_byte, F              ; x 4
        rlf     rx_byte, F              ; x 8
        addwf   rx_byte, W              ; x 10 (at most 90)
        addwf   rx_value, F             ; at most 290: a carry means above 255
        btfsc   STATUS, C
        goto    parser_next
        movf    rx_line+3, W
        call    parser_digit
        btfss   STATUS, C
        goto    parser_next
        addwf   rx_value, F
        btfsc   STATUS, C
        goto    parser_next             ; above 255: not a tap
        movf    rx_value, W
        sublw   MAX_TAP                 ; C clear when rx_value > MAX_TAP
        movf    rx_value, W
        btfss   STATUS, C
        movlw   MAX_TAP                 ; clamped: the last line of defence
        call    tap_apply
        goto    parser_next
parser_vent
        movf    rx_line, W
        xorlw   'V'
        btfss   STATUS, Z
        goto    parser_next
        movlw   d'0'
        call    tap_apply
parser_next
        clrf    rx_len
        clrf    rx_discard
        return

;-----------------------------------------------------------------------------------------
; parser_digit - W = an ASCII byte; returns W = its value 0..9 with C set, or C clear.
;   Uses:   W, rx_byte.   Banks: bank 0.   Cycles: 9 incl. call/return
;-----------------------------------------------------------------------------------------
parser_digit
        addlw   -'0'                    ; C set when the byte was >= '0'
        btfss   STATUS, C
        return
        movwf   rx_byte
        sublw   d'9'                    ; C set when the value is <= 9
        movf    rx_byte, W
        return

;-----------------------------------------------------------------------------------------
; tap_apply - apply tap W now and restart the host-silence timer (a valid command came).
;   In:     W = tap (0..MAX_TAP)
;   Uses:   W, tap, silence_ticks, TMR1, the digipot's variables
;   Banks:  bank 0
;   Cycles: 186 incl. call/return (digipot_write 174)
;-----------------------------------------------------------------------------------------
tap_apply
        movwf   tap
        call    digipot_write
        clrf    TMR1L                   ; a full 0.5 s from now, not from the last tick
        clrf    TMR1H
        bcf     PIR1, CCP1IF
        movlw   SILENCE_TICKS
        movwf   silence_ticks
        return

;-----------------------------------------------------------------------------------------
; silence_tick - every 10 ms (CCP1 special event): vent when the host has been silent for
;   SILENCE_TICKS ticks. Keeps venting nothing more after that: frames go on.
;   Uses:   W, tap, silence_ticks, the digipot's variables
;   Banks:  bank 0
;   Cycles: 7 incl. call/return; 181 when it vents
;-----------------------------------------------------------------------------------------
silence_tick
        movf    silence_ticks, F
        btfsc   STATUS, Z
        return                          ; no command held
        decfsz  silence_ticks, F
        return
        clrf    tap                     ; host silent for 0.5 s: vent
        goto    digipot_write
