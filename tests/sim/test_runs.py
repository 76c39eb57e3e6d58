"""The simulator node's ROS-free rules: which answers it takes for a tick."""

from sim_node.runs import TickAnswers

DT = 200_000_000


class CountingHealth:
    def __init__(self):
        self.rejected, self.values = [], {}

    def reject(self, reason):
        self.rejected.append(str(reason))

    def count(self, key, reason):
        self.values[key] = self.values.get(key, 0) + 1


def test_only_the_current_tick_is_answered_and_a_late_repeat_is_not_counted():
    health = CountingHealth()
    answers = TickAnswers(health, DT)
    assert answers.is_current('control/command', 5 * DT, 5 * DT)
    assert not answers.is_current('control/command', 4 * DT, 5 * DT)     # a late repeat
    assert health.rejected == []
    for stamp in (6 * DT, 3 * DT, 5 * DT + 1, 10**18):
        assert not answers.is_current('control/command', stamp, 5 * DT)
    assert len(health.rejected) == 4 and 'not the current tick' in health.rejected[0]
    assert not answers.is_current('control/command', 0, None)            # before the first


def test_the_first_answer_of_a_tick_is_kept_and_a_different_one_counted():
    health = CountingHealth()
    answers = TickAnswers(health, DT)
    assert answers.take('control/command', answers.commands, DT, 0.5)
    assert not answers.take('control/command', answers.commands, DT, 0.5)   # the same again
    assert health.values == {}
    assert not answers.take('control/command', answers.commands, DT, -3.0)
    assert answers.commands == {DT: 0.5} and health.values == {'duplicates': 1}
    answers.clear()
    assert answers.commands == {} and answers.paths == {}
