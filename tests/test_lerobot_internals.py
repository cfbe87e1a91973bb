"""The LeRobot internals lerobot-dfx calls are checked in one place: the installed LeRobot passes, a LeRobot that
changed them fails loudly; LeRobot's own factory finds the flow policy's processors by its type name."""

from __future__ import annotations

import pytest
from lerobot.policies.diffusion.modeling_diffusion import DiffusionModel

from lerobot_dfx.policies.flow.modeling_flow import FlowMatchingModel
from lerobot_dfx.policies.lerobot_internals import LeRobotInternalsError, check_diffusion_model, check_model


@pytest.mark.parametrize("model_class", [DiffusionModel, FlowMatchingModel])
def test_the_installed_lerobot_has_the_internals_we_call(model_class):
    check_diffusion_model(model_class)  # fails loudly on a LeRobot that renamed or re-signed them


def test_a_changed_internal_is_a_loud_error():
    class Renamed:
        def _prepare_global_conditioning(self, observations):  # a parameter renamed
            pass

        def conditional_sample(self, batch_size, global_cond=None, generator=None, noise=None):
            pass

    with pytest.raises(LeRobotInternalsError, match=r"_prepare_global_conditioning takes \('observations',\)"):
        check_diffusion_model(Renamed)

    class Gone:
        def _prepare_global_conditioning(self, batch):
            pass

    with pytest.raises(LeRobotInternalsError, match="conditional_sample is gone"):
        check_diffusion_model(Gone)


def test_a_model_without_the_scheduler_attributes_is_refused(tiny_base):
    check_model(tiny_base.model)
    del tiny_base.model.noise_scheduler
    with pytest.raises(LeRobotInternalsError, match="has no noise_scheduler"):
        check_model(tiny_base.model)


def test_lerobots_factory_finds_the_flow_processors(tiny_flow_dir):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    import lerobot_dfx.policies.flow  # noqa: F401  (registers dfx_flow)

    config = PreTrainedConfig.from_pretrained(tiny_flow_dir)
    assert config.type == "dfx_flow"
    pre, post = make_pre_post_processors(config, dataset_stats=None)
    assert pre.steps and post.steps
