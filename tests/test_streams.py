"""RunStreams: a run's numbers are its generator's sequence, whatever the other runs read."""

from __future__ import annotations

import pytest
import torch

from torchrl_stereonav.streams import RunStreams, derive_seed


def sequence(seed: int, n: int) -> torch.Tensor:
    return torch.rand(n, generator=torch.Generator().manual_seed(seed))


def test_each_run_reads_its_generator_in_order_across_refills_and_pauses():
    streams = RunStreams(seeds=[3, 4, 5], block=7)  # a small block: many refills, odd boundaries
    read = [[], [], []]
    generator = torch.Generator().manual_seed(0)
    for step in range(40):
        count = int(torch.randint(1, 6, (), generator=generator))
        active = torch.rand(3, generator=generator) < 0.7 if step % 2 else None
        values = streams.uniform(count, active)
        for r in range(3):
            if active is None or bool(active[r]):
                read[r].append(values[r])
    for r, seed in enumerate((3, 4, 5)):
        got = torch.cat(read[r])
        assert torch.equal(got, sequence(seed, got.numel()))


def test_state_round_trip_continues_the_same_numbers():
    first = RunStreams(seeds=[1, 2], block=5)
    first.uniform(3)
    first.uniform(4, torch.tensor([True, False]))
    copy = RunStreams(seeds=[9, 9], block=5)
    copy.load_state_dict(first.state_dict())
    for count in (2, 6, 1):
        assert torch.equal(first.uniform(count), copy.uniform(count))
    with pytest.raises(ValueError, match="cursor"):
        copy.load_state_dict({**first.state_dict(), "cursor": torch.tensor([99, 0])})


def test_bad_arguments_and_derived_seeds():
    with pytest.raises(ValueError, match="exactly one"):
        RunStreams()
    with pytest.raises(ValueError, match="block"):
        RunStreams(seeds=[0], block=0)
    assert derive_seed(3, 1) != derive_seed(3, 2) and 0 <= derive_seed(3, 1) < 2**63
    with pytest.raises(ValueError, match="seed"):
        derive_seed(-1, 1)
