// The plan list: status, stats, a preview and links per plan; refreshed while any plan is queued or running.
import { api, downloadLink, duration, el, imageInto, metres, pct } from '/static/common.js';

const REFRESH_MS = 2000;
const rows = new Map();      // plan id -> <tr>
let nextCursor = null;

function row(plan) {
  const s = plan.stats || {};
  const active = plan.status === 'queued' || plan.status === 'running';
  const status = active ? `${plan.status} ${plan.progress.percent.toFixed(0)} %`
    : plan.status === 'failed' && plan.error ? `failed: ${plan.error.code}` : plan.status;
  const img = el('img', { alt: plan.status === 'succeeded' ? 'preview' : '' });
  if (plan.status === 'succeeded') imageInto(img, plan.links.preview + '?width=160&height=120').catch(() => {});
  const links = el('td', { class: 'links' }, el('a', { href: plan.links.view }, 'view'));
  if (plan.status === 'succeeded') {
    links.append(downloadLink(plan.links.plan, 'plan.json', `plan-${plan.id}.json`));
    for (const [fmt, href] of Object.entries(plan.links.exports)) links.append(downloadLink(href, fmt));
  }
  const tr = el('tr', { 'data-plan': plan.id, 'data-status': plan.status },
    el('td', {}, img), el('td', {}, plan.mesh.filename), el('td', { class: `status-${plan.status}` }, status),
    el('td', {}, new Date(plan.created_at).toLocaleString()), el('td', { class: 'num' }, pct(s.coverage)),
    el('td', { class: 'num' }, s.viewpoints ?? '–'), el('td', { class: 'num' }, metres(s.path_length)),
    el('td', { class: 'num' }, duration(s.flight_time_s)), links);
  return tr;
}

function show(plans, append) {
  const body = document.querySelector('#plans tbody');
  for (const plan of plans) {
    const old = rows.get(plan.id);
    // a finished row does not change: keep it (and its loaded preview)
    if (old && old.dataset.status === plan.status && !['queued', 'running'].includes(plan.status)) continue;
    const tr = row(plan);
    if (old) old.replaceWith(tr);
    else if (append) body.append(tr);
    else body.prepend(tr);
    rows.set(plan.id, tr);
  }
}

async function load(cursor) {
  const page = await api('/plans?limit=20' + (cursor ? `&cursor=${encodeURIComponent(cursor)}` : ''));
  if (cursor) show(page.items, true);
  else show([...page.items].reverse(), false);
  if (cursor || nextCursor === null) nextCursor = page.next_cursor;
  document.getElementById('more').hidden = !nextCursor;
  return page.items;
}

async function refresh() {
  try {
    const items = await load(null);
    document.body.dataset.state = 'ready';
    if (items.some((p) => p.status === 'queued' || p.status === 'running')) setTimeout(refresh, REFRESH_MS);
  } catch (e) {
    document.getElementById('error').textContent = `${e.message}${e.code ? ` (${e.code})` : ''}`;
    document.getElementById('error').hidden = false;
    document.body.dataset.state = 'error';
  }
}

document.getElementById('more').addEventListener('click', () => load(nextCursor));
refresh();
