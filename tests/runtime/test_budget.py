"""Per-sender reply budgets (runtime.budget): a flooding sender cannot crowd out the others."""

from __future__ import annotations

import pytest

from runtime.budget import ReplyBudget, ReplyBudgetSettings

OPERATOR, FLOODER = (255, 190), (200, 1)


def test_a_flooding_sender_is_refused_once_its_bucket_is_empty_and_others_are_not() -> None:
    budget = ReplyBudget(ReplyBudgetSettings(replies_per_s=50, burst=100))
    answered = 0
    for i in range(1000):  # 1 000 requests of 10 replies each within 0.1 s
        if budget.allow(FLOODER, i * 1e-4):
            budget.spend(FLOODER, 10)
            answered += 1
    # The burst (10 requests of 10 replies), then one more once 0.1 s of refill (5 replies)
    # brought the bucket above zero: 110 replies in 0.1 s instead of 10 000.
    assert answered == 11
    assert budget.refused == 989
    assert budget.allow(OPERATOR, 0.1)  # the operator's own bucket is full


def test_the_bucket_refills_at_its_rate_and_a_reply_list_is_never_cut() -> None:
    budget = ReplyBudget(ReplyBudgetSettings(replies_per_s=50, burst=100))
    assert budget.allow(FLOODER, 0.0)
    budget.spend(FLOODER, 130)  # one request's 130 replies: all sent, the bucket at -30
    assert not budget.allow(FLOODER, 0.5)  # -30 + 25
    assert budget.allow(FLOODER, 0.7)  # -30 + 35 > 0
    budget.spend(FLOODER, 5)
    assert not budget.allow(FLOODER, 0.7)


def test_spoofed_sender_ids_do_not_grow_memory() -> None:
    budget = ReplyBudget(ReplyBudgetSettings(max_senders=8))
    for system_id in range(1000):
        budget.allow((system_id, 1), 0.0)
    assert len(budget._buckets) == 8


@pytest.mark.parametrize(
    "kwargs",
    [{"replies_per_s": 0.0}, {"burst": float("nan")}, {"max_senders": 0}],
)
def test_bad_settings_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        ReplyBudgetSettings(**kwargs)  # type: ignore[arg-type]
