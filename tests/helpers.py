"""Small assertions shared by several test modules."""


def one_line_refusal(capsys, code, *words):
    """A refusal on the CLI: exit code 2 and one sentence on stderr (no traceback) naming `words`."""
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err
