"""Without TLS anyone can declare ``hbox/<id>/alive``: what a host can detect, it reports.

A real TargetNode (FakeService) on loopback, a forger's raw zenoh session beside it, and the
real ``hbox list`` (its main) and HostClient. A forged token for an id nothing answers for is
listed as suspect; an impostor's queryable beside the real target makes two sessions answer
(suspect too); the real target alone is not suspect (the control). Waits are bounded, on counts.
"""

from __future__ import annotations

import pytest
import zenoh
from hapticbox.common.keys import DeviceKeys
from hapticbox.common.netconfig import host_config
from hapticbox.host.cli.main import main
from hapticbox.host.client import HostClient

from .conftest import DEVICE, Rig, endpoint, wait_until


def _hbox_list(capsys: pytest.CaptureFixture[str], port: int) -> tuple[int, str, str]:
    code = main(["--connect", endpoint(port), "--timeout", "2", "list"])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_a_forged_token_is_listed_as_suspect_the_real_target_is_not(
    rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _hbox_list(capsys, rig.port)
    assert (code, out.split(), err) == (0, [DEVICE], "")  # the control: the real target alone
    forger = zenoh.open(host_config(connect=endpoint(rig.port)))
    try:
        token = forger.liveliness().declare_token(DeviceKeys("ghost").alive)
        with HostClient(host_config(connect=endpoint(rig.port))) as c:
            assert wait_until(lambda: "ghost" in c.list_targets(timeout=0.5), timeout=10.0)
            assert list(c.suspects([DEVICE, "ghost"])) == ["ghost"]
        code, out, err = _hbox_list(capsys, rig.port)
        assert code == 0
        assert out.split() == ["box1", "ghost"]  # still listed: the token is there
        assert err.splitlines() == [
            "hbox list: WARNING: ghost is suspect: its liveliness token hbox/ghost/alive is there, but "
            "no session answers hbox/ghost/params: a forged token (without TLS anyone on the network "
            "can declare one) or a target half gone"
        ]
        token.undeclare()  # type: ignore[no-untyped-call]
    finally:
        forger.close()  # type: ignore[no-untyped-call]


def test_two_sessions_answering_for_a_target_make_it_suspect(
    rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    forger = zenoh.open(host_config(connect=endpoint(rig.port)))
    try:
        forger.declare_queryable(DeviceKeys(DEVICE).params, lambda q: q.reply(q.key_expr, b"fake"))
        with HostClient(host_config(connect=endpoint(rig.port))) as c:
            assert wait_until(lambda: DEVICE in c.suspects([DEVICE]), timeout=10.0)
            assert "2 zenoh sessions answer hbox/box1/params" in c.suspects([DEVICE])[DEVICE]
        code, out, err = _hbox_list(capsys, rig.port)
        assert (code, out.split()) == (0, [DEVICE])
        assert "hbox list: WARNING: box1 is suspect: 2 zenoh sessions answer hbox/box1/params" in err
    finally:
        forger.close()  # type: ignore[no-untyped-call]
