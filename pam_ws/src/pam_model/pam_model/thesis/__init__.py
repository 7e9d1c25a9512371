"""
Literal reproduction of the thesis's formulas and numbers (sections 1.6, 3.2-3.3, 5.1, App. F).

Modules: ``lilly`` (eqs. 1.2/1.3 K and B), ``trend_lines`` (Figs 5.1-5.10),
``muscle`` (section 3.3.1), ``arm`` (section 3.3.2), ``ibc`` (Appendix F: pole
placement, closed loop, harmonic inverse, tracking runs), ``summary_table``
(Tables 5.1-5.7 arithmetic), ``precision`` (printed-precision comparison),
``reproduction`` (the rows of ``pam thesis``). See README.md in this folder.

The thesis's units are kept here (cm, bar, and its own mixtures); the physical
model elsewhere in pam_model is SI.
"""
