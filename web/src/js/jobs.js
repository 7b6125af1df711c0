// Background jobs (experiments, frequency responses, cycle tests): one poller and one status
// header, shared by the panels that start them. A job is polled until it leaves queued/running;
// starting a new poll (or `isCurrent` turning false) ends the previous one.
import { get } from "./api.js";
import { h } from "./dom.js";

export const POLL_MS = 500;

/** True while the job may still change. */
export function jobActive(job) {
  return job.state === "queued" || job.state === "running";
}

/**
 * Poll `url` every POLL_MS while the job is active.
 * @param {string} url
 * @param {{isCurrent: () => boolean, onUpdate: (job: object) => void,
 *          onEnd: (job: object) => void, onError: (err: Error) => void}} hooks
 * @returns {() => void} cancel
 */
export function pollJob(url, { isCurrent, onUpdate, onEnd, onError }) {
  let timer = 0;
  let cancelled = false;
  const tick = async () => {
    if (cancelled || !isCurrent()) return;
    try {
      const job = await get(url);
      if (cancelled || !isCurrent()) return;
      onUpdate(job);
      if (jobActive(job)) timer = setTimeout(tick, POLL_MS);
      else onEnd(job);
    } catch (err) {
      onError(err);
    }
  };
  timer = setTimeout(tick, POLL_MS);
  return () => {
    cancelled = true;
    clearTimeout(timer);
  };
}

/** The job's id, state, progress bar and error, as the first children of its box. */
export function jobHeader(job) {
  const pct = Math.round((job.progress || 0) * 100);
  const parts = [
    h("div", {}, h("b", { text: `${job.id} ` }), h("span", { class: `status-${job.state}`, "data-state": job.state, text: job.state }), ` · ${pct} % · ${job.step || ""}`),
    h("progress", { max: "100", value: String(pct), "aria-label": `Progress of ${job.id}`, style: "width: 100%" }),
  ];
  if (job.error) parts.push(h("div", { style: "color: var(--bad)", text: job.error }));
  return parts;
}
