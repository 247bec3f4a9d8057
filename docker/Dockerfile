# The ERA workspace on the official ROS 2 Kilted image.
#
#   docker build -f docker/Dockerfile -t era .
#   docker run --rm -it era                       # ros2 run era_sim sim_node
#   docker run --rm -it era ros2 run era_controller policy_node
#
# The build runs the same script as `make setup` (scripts/setup.sh) with
# ERA_SYSTEM_ROS=1: ROS 2 comes from the image, the learner's Python packages
# from requirements.lock. CI runs that script on every change, but no Docker
# engine runs there, so the image itself is not built in CI.
# torch: pass --build-arg PIP_EXTRA_INDEX_URL=<a CPU wheel index> to avoid the
# default CUDA build.
FROM ros:kilted-ros-base

ARG PIP_EXTRA_INDEX_URL=
ENV PIP_EXTRA_INDEX_URL=${PIP_EXTRA_INDEX_URL} \
    ERA_SYSTEM_ROS=1

RUN apt-get update && apt-get install -y --no-install-recommends \
      python3-venv python3-dev python3-numpy python3-colcon-common-extensions \
      cmake g++ make \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY . /ws
RUN bash scripts/setup.sh

ENTRYPOINT ["/ws/docker/entrypoint.sh"]
CMD ["ros2", "run", "era_sim", "sim_node"]
