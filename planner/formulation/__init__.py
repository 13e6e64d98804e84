"""What is optimised: the two-level problem of eqs. (12)-(16) as named pieces (``problem``), the
structure and row layouts of its transcriptions (``layout``), a scenario mapped onto its numbers
(``transcription``), the stage form the stage SQP reads (``stage_data``), its numeric evaluation on
a scenario (``evaluate``) and the manoeuvre classes of paths (``manoeuvre``).

Every solver and the global search read the problem from here.
"""
