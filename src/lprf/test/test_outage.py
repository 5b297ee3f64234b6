"""OutageLog: a lasting loss is logged once, then reminded at most every reminder_s, and its end once."""

from lprf.outage import OutageLog


class Lines:
    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(("error", text))

    def info(self, text):
        self.lines.append(("info", text))


def test_a_lasting_loss_is_logged_once_then_reminded_and_its_end_once():
    now = [0.0]
    log = Lines()
    outage = OutageLog(log, reminder_s=30.0, clock=lambda: now[0])
    for step in range(4 * 70):  # 70 s of retries, four a second, each with its own error text
        now[0] = step * 0.25
        outage.fault(f"cannot open the port (try {step})")
    assert log.lines == [
        ("error", "cannot open the port (try 0)"),
        ("error", "cannot open the port (try 120) (still, 30 s since the loss)"),
        ("error", "cannot open the port (try 240) (still, 60 s since the loss)"),
    ]
    now[0] = 70.0
    outage.cleared("the table is back")
    outage.cleared("the table is back")  # no outage any more: nothing
    assert log.lines[-1] == ("info", "the table is back after 70.0 s") and len(log.lines) == 4
    outage.fault("lost again")  # a new outage is logged at once
    assert log.lines[-1] == ("error", "lost again") and outage.active
