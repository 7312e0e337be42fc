"""The exit codes of every command (README "Command line").

    0    success
    1    a solve failed, or another process of a multi-process study was lost (the reason on
         stderr; nothing written for that output)
    2    bad input: one sentence on stderr naming the field, the value and what would be
         valid (argparse's usage errors too); nothing written
    130  interrupted (Ctrl-C); the message says what was kept
"""

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
